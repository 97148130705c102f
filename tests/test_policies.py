"""Scripted policies and privileged planners on the fixed scenarios (jaxnav.policies)."""

import importlib.util
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import policies as Pol
from jaxnav.evaluate.baselines import evaluate_policy
from jaxnav.evaluate.scenarios import scenario_keys
from jaxnav.sim import driver
from jaxnav.sim import layout as L
from tests.sim.test_interactions import ENV, NO_SPAWN, _scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = dict(n_vehicles=4, n_pedestrians=2)


@pytest.fixture(scope="module")
def tables():
    opts = Pol.PolicyOptions(horizon_s=3.0, copies=2)
    # planner_blind and the planner_knows_* run one program with different redraws of the
    # internal states (tested below, unit by unit), and planner_motion runs it with the filter's
    # draws: leaving the first three out saves three planner compiles (~15 s each)
    # planner_motion_prior is planner_motion with another model world (checked below without a
    # compile); always_wait is evaluated beside the eval command below
    names = [n for n in Pol.POLICIES if (n not in Pol.PLANNERS or n == "planner_informed")
             and n not in ("planner_motion_prior", "always_wait")]
    return {name: evaluate_policy(name, episodes=24, p_aggressive=[0.5, 0.9], options=opts, **SMALL)
            for name in names}


@pytest.mark.slow
def test_rows_sum_to_one_and_fixed_policies_behave(tables):
    for name, t in tables.items():
        assert [r["p_aggressive"] for r in t.rows] == [0.5, 0.9] and all(r["method"] == name for r in t.rows)
        for r in t.rows:
            total = r["completion_rate_mean"] + r["collision_rate_mean"] + r["timeout_rate_mean"]
            assert abs(total - 1.0) < 1e-9 and r["ade_mean"] is None
            if name in Pol.INFERS:      # the filter's most likely states: real accuracies
                assert all(0.0 <= r[f"{m}_mean"] <= 1.0 for m in ("trait_acc", "intention_acc", "trait_acc_near"))
            else:
                assert r["trait_acc_mean"] is None
    # the informed planner completes at least as often as driving blind, with fewer collisions
    go, informed = tables["always_go"].rows, tables["planner_informed"].rows
    for g, i in zip(go, informed):
        assert i["collision_rate_mean"] <= g["collision_rate_mean"]
    # every collision is attributed to what the ego hit: each kind at most the collision rate,
    # together at least it (two at once are possible); always-go mostly hits crossing non-yielders
    kinds = [f"collision_{k}_rate_mean" for k in ("pedestrian", "stop_sign", "yielder", "non_yielder")]
    for t in tables.values():
        for r in t.rows:
            assert all(0.0 <= r[k] <= r["collision_rate_mean"] for k in kinds)
            assert sum(r[k] for k in kinds) >= r["collision_rate_mean"] - 1e-9
    assert go[0]["collision_non_yielder_rate_mean"] > go[0]["collision_yielder_rate_mean"]
    # the motion planner that keeps the prior 0.5 models the world it drives in with p(Aggressive)
    # 0.5 and nothing else changed; where the world's is 0.5 that is the world itself
    world = jaxnav.make("four_way", **SMALL).default_params
    for p in (0.5, 0.9):
        told = world.replace(p_aggressive=jnp.float32(p))
        kept = Pol.model_params("planner_motion_prior", told, Pol.PolicyOptions())
        assert float(kept.p_aggressive) == 0.5 and Pol.model_params("planner_motion", told) is told
        same = [np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree.leaves(kept), jax.tree.leaves(told))]
        assert all(same) == (p == 0.5) and sum(not x for x in same) == (p != 0.5)


@pytest.mark.slow
def test_same_scenarios_as_the_driver_loop_batch_and_queue_independent():
    opts = Pol.PolicyOptions()
    a = evaluate_policy("always_go", episodes=12, **SMALL, options=opts)        # a work queue on 2
    b = evaluate_policy("always_go", episodes=12, batch_size=5, **SMALL, options=opts, slots=None)
    for k in ("goal", "collision", "timeout", "steps"):
        np.testing.assert_array_equal(a.episode_stats[k], b.episode_stats[k])
    # by hand: reset fold_in(key_i, 0), step t with fold_in(key_i, t + 1), always action 2
    env = jaxnav.make("four_way", **SMALL)
    p = env.default_params
    keys = scenario_keys(12)

    def one(k):
        obs, st, _ = env.reset_with_labels(jax.random.fold_in(k, 0), p)

        def body(c, t):
            st, alive, goal = c
            _, k_env = jax.random.split(jax.random.fold_in(k, t + 1))
            _, st, _, te, tr, info = env.step(k_env, st, 2, p)
            goal = goal | (alive & info["goal"])
            return (st, alive & ~(te | tr), goal), None

        return jax.lax.scan(body, (st, jnp.asarray(True), jnp.asarray(False)), jnp.arange(250))[0][2]

    goals = np.asarray(jax.jit(jax.vmap(one))(keys))
    np.testing.assert_array_equal(a.episode_stats["goal"][0, 0], goals)


def test_redrawn_internal_states_follow_the_prior():
    veh = _scene({}, ego_s=-12.0).vehicles
    veh = jax.tree.map(lambda x: jnp.broadcast_to(x, (4000,) + x.shape), veh)
    for p_aggr in (0.2, 0.8):
        params = NO_SPAWN.replace(p_aggressive=p_aggr)
        keys = jax.random.split(jax.random.key(3), 4000)
        out = jax.vmap(lambda v, k: Pol.redraw_internal_states(v, k, params))(veh, keys)
        trait = np.asarray(out.trait).ravel()
        assert abs(trait.mean() - p_aggr) < 0.02
        p_yield_given_cons = (np.asarray(out.intention).ravel()[trait == 0] == 0).mean()
        assert abs(p_yield_given_cons - 0.9) < 0.02


def test_partly_informed_redraws_keep_what_the_planner_knows():
    from jaxnav.sim import params as SP
    veh = _scene({}, ego_s=-12.0).vehicles
    n = veh.s.shape[0]
    veh = jax.tree.map(lambda x: jnp.broadcast_to(x, (4000,) + x.shape), veh)
    idx = jnp.arange(4000 * n).reshape(4000, n)
    veh = veh.replace(trait=(idx % 2).astype(jnp.int32), intention=((idx // 2) % 2).astype(jnp.int32))
    p_aggr = 0.7
    params = NO_SPAWN.replace(p_aggressive=p_aggr)
    keys = jax.random.split(jax.random.key(5), 4000)
    for keep in ("intention", "trait"):
        out = jax.vmap(lambda v, k: Pol.redraw_internal_states(v, k, params, keep))(veh, keys)
        trait, intention = np.asarray(out.trait).ravel(), np.asarray(out.intention).ravel()
        kept = np.asarray(getattr(veh, keep)).ravel()
        np.testing.assert_array_equal(np.asarray(getattr(out, keep)).ravel(), kept)
        if keep == "intention":     # P(aggressive | yield) = .7 * .1 / (.7 * .1 + .3 * .9) = 0.2059
            assert abs(trait[intention == 0].mean() - 0.07 / 0.34) < 0.01
            assert abs(trait[intention == 1].mean() - 0.63 / 0.66) < 0.01
        else:                       # P(not yield | trait) = 0.1 / 0.9 as the prior says
            assert abs(intention[trait == 0].mean() - 0.1) < 0.01
            assert abs(intention[trait == 1].mean() - 0.9) < 0.01
        v_des = np.asarray(out.v_des).ravel()   # the class parameters follow the drawn class
        for t in (0, 1):
            for i in (0, 1):
                sel = (trait == t) & (intention == i)
                assert abs(v_des[sel].mean() - SP.DESIRED_SPEED_MEAN[t, i]) < 0.02
    with pytest.raises(ValueError, match="keep"):
        Pol.redraw_internal_states(veh, keys[0], params, "speed")


@pytest.mark.slow
def test_the_informed_planner_goes_before_a_yielder_and_holds_for_a_non_yielder():
    # the ego stopped at its line; an east-lane driver arriving in ~2 s, nothing else
    ego_s = L.EGO_STOP_S - 2.25 - 0.3
    decisions = {}
    for knows in ("all", "intention"):                       # the intention is what decides here
        name = {"all": "planner_informed", "intention": "planner_knows_intention"}[knows]
        planner, privileged = Pol.make_policy(name, ENV, NO_SPAWN, Pol.PolicyOptions(horizon_s=6.0, copies=4))
        assert privileged
        planner = jax.jit(planner)                           # one compile serves both scenes
        for intention in (0, 1):
            st = _scene({0: (L.LANE_HALF - 22.0, 8.5, 0, intention, False)}, ego_s=ego_s)
            ob = driver.PrivilegedObservation(obs=jnp.zeros((ENV.num_agents, 7)), trait=st.vehicles.trait,
                                              intention=st.vehicles.intention,
                                              true_pos=jnp.zeros((ENV.num_agents, 2)),
                                              new_agent=jnp.zeros(ENV.num_agents, bool),
                                              episode_start=jnp.asarray(False), state=st)
            _, action, extras = planner(jnp.int32(0), ob, jax.random.key(0))
            decisions[knows, intention] = (int(action), bool(extras["go_ok"]))
    for knows in ("all", "intention"):
        assert decisions[knows, 0] == (Pol.GO, True)          # a yielder: the go plan survives
        assert decisions[knows, 1][1] is False and decisions[knows, 1][0] != Pol.GO
    # told the yielder does not yield (a flip draw below 0.5 for its slot), the informed planner holds
    key = next(k for k in (jax.random.fold_in(jax.random.PRNGKey(0), i) for i in range(64))
               if float(jax.random.uniform(k, (ENV.n_vehicles,))[0]) < 0.5)
    planner, _ = Pol.make_policy("planner_informed", ENV, NO_SPAWN,
                                 Pol.PolicyOptions(horizon_s=6.0, manipulate="yield2not"))
    st = _scene({0: (L.LANE_HALF - 22.0, 8.5, 0, 0, False)}, ego_s=ego_s)
    ob = ob.replace(trait=st.vehicles.trait, intention=st.vehicles.intention, state=st)
    carry, action, extras = jax.jit(planner)(key, ob, jax.random.key(0))
    assert bool(extras["flipped"][0]) and int(extras["flip_eligible"].sum()) == 1
    assert int(action) != Pol.GO and not bool(extras["go_ok"])
    np.testing.assert_array_equal(np.asarray(carry), np.asarray(key))          # the draws' key is kept


def test_pedestrians_follow_the_given_world_unless_overridden():
    opts = Pol.PolicyOptions()
    world = jaxnav.make("four_way", **SMALL).default_params.replace(pedestrians=False)
    kept = evaluate_policy("always_go", episodes=12, env_params=world, **SMALL, options=opts)
    forced = evaluate_policy("always_go", episodes=12, env_params=world, pedestrians=True, **SMALL, options=opts)
    default = evaluate_policy("always_go", episodes=12, **SMALL, options=opts)
    assert [r["pedestrians"] for r in (kept.rows[0], forced.rows[0], default.rows[0])] == [False, True, True]
    for k in ("goal", "collision", "timeout", "steps"):               # the layout's default world has them
        np.testing.assert_array_equal(forced.episode_stats[k], default.episode_stats[k])


def test_plan_choice_counts_the_quorum_of_copies():
    """go when the go plan survives in at least a fraction ``quorum`` of the copies; else hold
    when holding is safe; else the plan whose worst copy survives longer (ties go)."""
    hit = lambda *b: jnp.asarray(b, bool)
    t = lambda *v: jnp.asarray(v, jnp.int32)
    go_hit, go_t = hit(False, False, False, True), t(60, 60, 60, 12)      # go survives in 3 of 4
    hold_hit, hold_t = hit(False, False, False, False), t(60, 60, 60, 60)
    choose = lambda q, *a: tuple(bool(x) for x in Pol.plan_choice(*a, quorum=q))
    assert choose(1.0, go_hit, go_t, hold_hit, hold_t) == (False, True, False)    # worst case: hold
    assert choose(0.75, go_hit, go_t, hold_hit, hold_t) == (True, True, True)     # 3 of 4 suffice
    assert choose(0.8, go_hit, go_t, hold_hit, hold_t) == (False, True, False)
    # neither safe: the plan whose worst copy lasts longer (hold collides at step 5, go at 12)
    hold_hit, hold_t = hit(True, False, False, False), t(5, 60, 60, 60)
    assert choose(1.0, go_hit, go_t, hold_hit, hold_t) == (False, False, True)
    assert choose(1.0, go_hit, go_t, hold_hit, t(30, 60, 60, 60)) == (False, False, False)
    assert choose(1.0, go_hit, go_t, hold_hit, t(12, 60, 60, 60)) == (False, False, True)   # a tie goes


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown policy"):
        evaluate_policy("teleport", episodes=2)
    with pytest.raises(ValueError, match="p_aggressive"):
        evaluate_policy("always_go", episodes=2, p_aggressive=[1.5])
    with pytest.raises(ValueError, match="copies"):
        Pol.PolicyOptions(copies=0)
    for q in (0.0, 1.5):
        with pytest.raises(ValueError, match="quorum"):
            Pol.PolicyOptions(quorum=q)
    with pytest.raises(ValueError, match="manipulate"):
        Pol.PolicyOptions(manipulate="cons2aggr")
    with pytest.raises(ValueError, match="prior_p_aggressive"):
        Pol.PolicyOptions(prior_p_aggressive=1.5)
    with pytest.raises(ValueError, match="told the intentions"):
        Pol.make_policy("planner_blind", ENV, NO_SPAWN, Pol.PolicyOptions(manipulate="yield2not"))


def test_flipped_intentions_touch_only_eligible_present_drivers():
    n = 4000
    intention = jnp.asarray(np.arange(n) % 2, jnp.int32)
    active = jnp.asarray(np.arange(n) % 5 != 0)
    z = jnp.zeros(n)
    vehicles = jaxnav.sim.state.VehicleState(s=z, v=z, active=active, trait=intention, intention=intention,
                                             v_des=z, s0=z, stopped=active & False, committed=active & False)
    for mode, want in (("yield2not", 0), ("not2yield", 1)):
        told, eligible, flipped = Pol.flip_intentions(vehicles, jax.random.key(3), mode)
        eligible, flipped = np.asarray(eligible), np.asarray(flipped)
        np.testing.assert_array_equal(eligible, np.asarray(active) & (np.asarray(intention) == want))
        assert abs(flipped[eligible].mean() - 0.5) < 0.03 and not flipped[~eligible].any()
        np.testing.assert_array_equal(np.asarray(told.intention), np.where(flipped, 1 - np.asarray(intention), intention))
    with pytest.raises(ValueError, match="intention flip"):
        Pol.flip_intentions(vehicles, jax.random.key(0), "cons2aggr")


@pytest.mark.slow
def test_eval_cli_adds_policy_rows(capsys):
    spec = importlib.util.spec_from_file_location("eval_cli", os.path.join(ROOT, "eval.py"))
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    assert cli.main(["--policy", "always_go", "always_wait", "--episodes", "6"]) == 0
    out = capsys.readouterr().out
    assert "always_go" in out and "always_wait" in out
    wait = evaluate_policy("always_wait", episodes=6).rows[0]          # the program the command compiled
    assert wait["completion_rate_mean"] == 0.0 and wait["timeout_rate_mean"] == 1.0
    with pytest.raises(SystemExit) as e:
        cli.main(["--policy", "teleport"])
    assert e.value.code == 2


@pytest.mark.slow
def test_headroom_bench_runs_a_changed_world(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("headroom", os.path.join(ROOT, "bench", "headroom.py"))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "h.json"
    bench.main(["--episodes", "6", "--p-aggressive", "0.5", "--layouts", "four_way", "--policies", "always_go",
                "--no-identify", "--env", "ego=false", "--json", str(out)])
    import json

    res = json.loads(out.read_text())
    assert res["env"] == {"ego": False}
    # without the ego nothing can complete: the episode ends only by time-out
    row = res["layouts"]["four_way"]["always_go"]["rows"][0]
    assert row["completion"] == 0.0 and row["timeout"] == 1.0
    assert "ego=False" in capsys.readouterr().out
    # the supervised identifiability run on a tiny reader: 2 iterations of 2 envs x 4 steps
    bench.main(["--episodes", "4", "--p-aggressive", "0.5", "--layouts", "four_way", "--policies", "always_go",
                "--identify", "encoder.hidden=8", "num_envs=2", "rollout_len=4", "iterations=2", "epochs=1",
                "--json", str(out)])
    ident = json.loads(out.read_text())["layouts"]["four_way"]["identifiability"]
    assert ident["train_env_steps"] == 2 * 2 * 4 and 0.0 <= ident["trait_acc"] <= 1.0
    assert "identifiability (ISI trained supervised on mixed-ego rollouts, 16 steps" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        bench.main(["--env", "speed=3"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        bench.main(["--identify-chunk", "0"])
    assert e.value.code == 2
    # a checkpoint directory of another identifiability run is refused before any policy runs
    ck = tmp_path / "ck" / "four_way"
    ck.mkdir(parents=True)
    (ck / "identify_config.json").write_text(json.dumps({"layout": "t_junction", "slots": [8, 4], "env_params": {},
                                                       "identify": {}}))
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        bench.main(["--layouts", "four_way", "--identify-checkpoint", str(tmp_path / "ck")])
    assert e.value.code == 2
    err = capsys.readouterr()
    assert "layout: saved 't_junction', now 'four_way'" in err.err and "always_go" not in err.out


@pytest.mark.research
def test_trait_cue_diagnostic_runs(capsys):
    spec = importlib.util.spec_from_file_location("trait_cues", os.path.join(ROOT, "research", "trait_cues.py"))
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--batch", "4", "--env", "max_steps=20"])
    out = capsys.readouterr().out
    assert "4 worlds x 20 steps" in out
    for row in ("all", "within 30 m", "crossing lanes", "stop-sign lane"):
        assert row in out
    assert "desired_speed+min_gap+intention 0.95" in out          # the four-way's ceiling, 0.958
    # the standing rule on hand-made vehicle-steps: stood 0 / 1 / 3 / 6 s, the last two conservative
    stood = np.array([0.0, 1.0, 3.0, 6.0, 9.0])
    cons = np.array([False, False, True, True, False])
    mask = np.array([True, True, True, True, False])                 # the 9 s step is not counted
    assert bench.standing_rule(stood, cons, mask) == (1.0, 1.5)      # first tau above 1 s
    acc, tau = bench.standing_rule(stood, cons, np.ones(5, bool), taus=np.array([0.0, 2.0, 7.0]))
    assert (acc, tau) == (0.8, 2.0)
    with pytest.raises(SystemExit) as e:
        bench.main(["--env", "p_aggressive=2"])
    assert e.value.code == 2


def _queue_world(policy_name: str):
    """A 30-step four-way world (most episodes end by the time limit), 7 scenario keys, a scripted
    policy, and ``run(world, keys, slots)``: run_scenarios' per-episode stats."""
    from jaxnav.evaluate.scenarios import run_scenarios
    env = jaxnav.make("four_way", **SMALL)
    world = env.default_params.replace(max_steps=30)
    policy, _ = Pol.make_policy(policy_name, env, world, Pol.PolicyOptions())
    no_extras = lambda ob, a, ex, res: dict(trait_correct=jnp.zeros(4, bool), intention_correct=jnp.zeros(4, bool))

    def run(w, keys, slots, **kw):
        return run_scenarios(env, policy, jnp.zeros((keys.shape[0],), jnp.int32), w, keys, 30, horizon=1,
                             step_record=no_extras, slots=slots, **kw)

    return env, world, scenario_keys(7), policy, run


def test_work_queue_runs_every_scenario_once_with_its_own_keys():
    # 7 scenarios on 1 and 3 environments, against all 7 side by side: the same episode of
    # every scenario, whatever took it
    _, p, keys, _, run = _queue_world("gap")
    ref = jax.tree.map(np.asarray, jax.jit(lambda: run(p, keys, None)[0])())
    assert ref["timeout"].any() and ref["steps"].max() == 30
    assert ((ref["goal"].astype(int) + ref["collision"] + ref["timeout"]) == 1).all()
    for slots in (1, 3):
        out = jax.jit(lambda: run(p, keys, slots)[0])()
        for k in ref:
            np.testing.assert_array_equal(np.asarray(out[k]), ref[k], err_msg=f"{k}, slots={slots}")
    with pytest.raises(ValueError, match="trace"):
        run(p, keys, 3, trace=True)


def test_one_work_queue_serves_a_sweep_over_worlds():
    # 7 scenarios in each of two worlds (p(Aggressive) 0.1 and 0.9) as one queue on 2 x 2
    # environments, a world per scenario: each world's episodes are those of its own queue
    # side by side, and the worlds differ (the world is not shared by mistake)
    from jaxnav.evaluate.scenarios import run_queued, sweep_queued
    from jaxnav.sim.scenarios import batched_params
    env, base, keys, policy, run = _queue_world("always_go")
    worlds = batched_params(base, [0.1, 0.9])
    swept = jax.tree.map(np.asarray, jax.jit(lambda: sweep_queued(lambda w, k, s: run(w, k, s)[0], worlds, keys, 2))())
    assert swept["steps"].shape == (2, 7)
    for i, pa in enumerate((0.1, 0.9)):
        ref = jax.jit(lambda: run(base.replace(p_aggressive=jnp.float32(pa)), keys, None)[0])()
        for k in ref:
            np.testing.assert_array_equal(swept[k][i], np.asarray(ref[k]), err_msg=f"{k}, p={pa}")
    assert swept["entered_aggressive"][1].sum() > swept["entered_aggressive"][0].sum()
    with pytest.raises(ValueError, match="2 worlds for 7 scenarios"):
        run_queued(env, policy, jnp.zeros((7,), jnp.int32), worlds, keys, 10, fold=lambda s, *a: s, stats0={}, slots=2)
