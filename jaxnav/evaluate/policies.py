"""Scripted policies and privileged planners: the yardstick learned methods are judged against.

Each is an ordinary driver policy ``policy(carry, ob, key) -> (carry, action, extras)``
(:mod:`jaxnav.sim.driver`) and runs on exactly the evaluation's fixed scenarios
(:func:`evaluate_policy`), so its rows sit beside a trained method's in one :class:`EvalTable`.

=================  =============================================================================
``always_go``      target 4.5 m/s at every step.
``always_wait``    target 0 m/s at every step (parks where it starts).
``gap``            gap acceptance on the *observation* only: drive to the stop line, wait there
                   until no observed vehicle reaches the conflict box within ``critical_gap_s``
                   (2.5 s) and no pedestrian is on the ego's crosswalks, then go.
``planner_informed``  privileged lookahead from the true state: simulate ``go`` (4.5 m/s from
                   now on) and ``hold`` (wait at the stop line) for ``horizon_s`` (6 s) with fresh
                   random keys; go if ``go`` survives, else hold if ``hold`` survives, else
                   whichever survives longer.
``planner_blind``  the same lookahead on ``copies`` (4) copies of the state in which every
                   driver's trait, intention, desired speed and minimum gap are redrawn from the
                   prior (``p_aggressive``, ``P(yield | trait)``); a plan survives only if it
                   survives in every copy (or, with ``quorum`` q < 1, in at least a fraction q
                   of them: a risk-taking blind planner).
``planner_knows_intention``  ``planner_blind`` that knows every driver's true intention: trait
                   redrawn from its posterior given the intention, desired speed and minimum gap
                   from the class so drawn.
``planner_knows_trait``  ``planner_blind`` that knows every driver's true trait: intention redrawn
                   from ``P(yield | trait)``, desired speed and minimum gap from the class.
``planner_motion``  ``planner_blind`` whose copies draw the internal states from a Bayes
                   filter's posterior given every driver's motion so far
                   (:mod:`jaxnav.evaluate.belief`) instead of the prior: the best a reader of the
                   motion who knows the driver model exactly can do. Its inference metrics are
                   the posterior's most likely trait and intention.
=================  =============================================================================

The planners' difference is the *value of internal states*: both see the true physical state
(positions, speeds, the vertical drivers' stop/commit flags) and differ only in knowing the
drivers' internal states; the two ``planner_knows_*`` split that value into the part the
intention carries and the part the trait carries. Cost per decision: ``2 x copies x horizon_s / 0.1`` simulator
transitions (:meth:`jaxnav.sim.env.IntersectionEnv.simulate`); ``bench/headroom.py`` reports the
seconds per scenario.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.evaluate import belief
from jaxnav.evaluate.metrics import METRICS, reduce_metrics
from jaxnav.evaluate.scenarios import (batched_params, eval_key, in_chunks, run_scenarios, scenario_keys,
                                       with_pedestrians)
from jaxnav.evaluate.table import EvalTable
from jaxnav.learn.variants import p_aggressive_given_intention
from jaxnav.sim import drivers
from jaxnav.sim import ego as E
from jaxnav.sim import layout as L

GO, CREEP, STOP = 2, 1, 0
PLANNERS = {"planner_informed": "all", "planner_blind": "none", "planner_knows_intention": "intention",
            "planner_knows_trait": "trait"}   # name -> which internal states the planner knows
POLICIES = ("always_go", "always_wait", "gap") + tuple(PLANNERS) + ("planner_motion",)
INFERS = ("planner_motion",)   # policies whose extras carry inferred states (inference metrics)


@dataclasses.dataclass(frozen=True)
class PolicyOptions:
    """Parameters of the scripted policies (hashable: one compiled evaluation per value).

    Attributes:
      critical_gap_s: ``gap``: the smallest time (s) before an observed vehicle reaches the
        conflict box for which the ego goes (2.5 s: on 256 scenarios at p = 0.5, 1.5 / 2.0 /
        2.5 / 3.0 s gave completion 0.59 / 0.50 / 0.45 / 0.41 with collisions 0.14 / 0.08 /
        0.07 / 0.06).
      horizon_s: planners: lookahead (s) of each simulated plan.
      copies: ``planner_blind`` and ``planner_knows_*``: copies with redrawn internal states
        (``planner_informed`` uses one copy of the true state).
      quorum: the fraction of copies in which a plan must survive to count as safe (1.0: every
        copy, the worst case; lower values trade collisions for fewer time-outs). With one
        copy (``planner_informed``) any quorum in (0, 1] is the same rule.
    """

    critical_gap_s: float = 2.5
    horizon_s: float = 6.0
    copies: int = 4
    quorum: float = 1.0

    def __post_init__(self):
        if not self.critical_gap_s > 0 or not self.horizon_s > 0:
            raise ValueError(f"critical_gap_s and horizon_s must be > 0, got {self}")
        if int(self.copies) < 1:
            raise ValueError(f"copies must be >= 1, got {self.copies!r}")
        if not 0.0 < self.quorum <= 1.0:
            raise ValueError(f"quorum must lie in (0, 1], got {self.quorum!r}")


def _no_extras(n):
    return {"trait_correct": jnp.zeros((n,), bool), "intention_correct": jnp.zeros((n,), bool)}


# ================================================================================================
# FIXED AND OBSERVATION-ONLY POLICIES
# ================================================================================================

def constant_policy(action: int):
    """Always the same action (``GO`` = always-go, ``STOP`` = always-wait)."""

    def policy(carry, ob, key):
        return carry, jnp.int32(action), {}

    return policy


def hold_action(ego_s, ego_v=None):
    """Drive up to the stop line and wait there: 4.5 m/s while more than 6 m before it, then
    1 m/s, and 0 m/s from 0.5 m before it on (and once past it)."""
    return approach_action(L.EGO_STOP_S - (ego_s + E.HALF_LEN))


def approach_action(to_line):
    """The approach of :func:`hold_action` from the front bumper's distance to the stop line (m)."""
    return jnp.where(to_line > 6.0, GO, jnp.where(to_line > 0.5, CREEP, STOP)).astype(jnp.int32)


def gap_policy(n_vehicles: int, critical_gap_s: float):
    """Gap acceptance on the observation ``[A, 7]`` (noisy positions and velocities only).

    A vehicle threatens the turn while its nearest bumper has not passed the conflict box
    (``|x|, |y| < 3.5 m``) and it would reach the box within ``critical_gap_s`` at its observed
    speed. A pedestrian blocks it while on the south crosswalk near the ego's lane or on the
    west crosswalk where the ego leaves the box. Once the ego's front is past its stop line it
    goes on.
    """
    n = n_vehicles
    box, hl = L.BOX_HALF, E.HALF_LEN

    def policy(carry, ob, key):
        o = ob.obs
        ey = o[0, 1]
        to_line = -L.STOP_LINE - (ey + hl)                   # valid on the straight approach
        on_approach = ey < -box
        x, y, vx, vy, present = (o[1:1 + n, i] for i in (0, 1, 2, 3, 6))
        present = present > 0.5
        horizontal = jnp.abs(y) < box
        east = horizontal & (y < 0)
        # time for the front bumper to reach the box; "passed" once the rear has left it
        t_east = (-box - (x + hl)) / jnp.maximum(vx, 0.1)
        t_west = (x - hl - box) / jnp.maximum(-vx, 0.1)
        t_vert = (y - hl - box) / jnp.maximum(-vy, 0.1)
        passed_east, passed_west, passed_vert = x - hl > box, x + hl < -box, y + hl < -box
        threat = jnp.where(horizontal, jnp.where(east, (t_east < critical_gap_s) & ~passed_east,
                                                  (t_west < critical_gap_s) & ~passed_west),
                           (t_vert < critical_gap_s) & ~passed_vert)
        vehicles_clear = ~jnp.any(present & threat)
        px, py, pp = o[1 + n:, 0], o[1 + n:, 1], o[1 + n:, 6] > 0.5
        on_south = (py > -L.CROSSWALK_FAR - 0.5) & (py < -L.CROSSWALK_NEAR + 0.5) & (px > -1.0) & (px < box + 1.0)
        on_west = (px > -L.CROSSWALK_FAR - 0.5) & (px < -L.CROSSWALK_NEAR + 0.5) & (py > -1.0) & (py < box + 1.0)
        peds_clear = ~jnp.any(pp & (on_south | on_west))
        committed = ~on_approach | (to_line < -0.5)
        action = jnp.where(committed | (vehicles_clear & peds_clear), GO, approach_action(to_line)).astype(jnp.int32)
        return carry, action, {}

    return policy


# ================================================================================================
# PRIVILEGED LOOKAHEAD PLANNERS
# ================================================================================================

def redraw_internal_states(vehicles, key, params, keep: str = "none"):
    """``vehicles`` with the internal states a planner does not know drawn afresh, every field
    ``[N]``. ``keep``: ``"none"`` — trait, intention, desired speed and minimum gap all from the
    prior of ``params`` (trait ~ Bernoulli(p_aggressive), intention ~ P(yield | trait));
    ``"intention"`` — the true intention kept and the trait drawn from its posterior given it,
    P(aggressive | i) = p·P(i | aggr.) / (p·P(i | aggr.) + (1 − p)·P(i | cons.)); ``"trait"`` — the
    true trait kept and the intention drawn from P(yield | trait). Desired speed and minimum gap
    are always redrawn from the (trait, intention) class, as :func:`drivers.sample_drivers` does."""
    if keep not in ("none", "intention", "trait"):
        raise ValueError(f"keep must be 'none', 'intention' or 'trait', got {keep!r}")
    u = jax.random.uniform(key, (4,) + vehicles.s.shape)
    z = jax.random.normal(jax.random.fold_in(key, 1), vehicles.s.shape)
    trait, intention, v_des, s0 = drivers.sample_drivers(u[0], u[1], z, u[2], params)
    if keep == "none":
        return vehicles.replace(trait=trait, intention=intention, v_des=v_des, s0=s0)
    if keep == "trait":
        trait = vehicles.trait
        p_yield = jnp.where(trait == 1, params.p_yield_aggressive, params.p_yield_conservative)
        intention = (u[1] >= p_yield).astype(jnp.int32)
    else:
        intention = vehicles.intention
        post = p_aggressive_given_intention(intention == 0, params.p_aggressive, params.p_yield_conservative,
                                            params.p_yield_aggressive)
        trait = (u[0] < post).astype(jnp.int32)
    # the class parameters given the (kept, drawn) class: uniforms outside [0, 1] pin
    # sample_drivers' class draws (trait = u < p, not yield = u >= P(yield | trait)) for any p
    u_trait = jnp.where(trait == 1, -1.0, 2.0)
    u_intent = jnp.where(intention == 1, 2.0, -1.0)
    trait, intention, v_des, s0 = drivers.sample_drivers(u_trait, u_intent, z, u[2], params)
    return vehicles.replace(trait=trait, intention=intention, v_des=v_des, s0=s0)


def plan_outcome(env, state, plan: int, key, params, steps: int):
    """Simulate ``plan`` (``GO``: 4.5 m/s throughout; ``STOP``: :func:`hold_action`) for
    ``steps`` transitions from ``state``. Returns ``(collided bool, steps survived int)``: a goal
    within the horizon counts as surviving it."""

    def body(c, k):
        st, alive, survived = c
        action = jnp.where(plan == GO, GO, hold_action(st.ego.s)).astype(jnp.int32)
        st, _, terminated, info = env.simulate(k, st, action, params)
        collided = alive & info["collision"]
        survived = survived + (alive & ~collided).astype(jnp.int32)
        return (st, alive & ~terminated, survived), collided

    (_, _, survived), collided = jax.lax.scan(body, (state, jnp.asarray(True), jnp.zeros((), jnp.int32)),
                                              jax.random.split(key, steps))
    return collided.any(), jnp.where(collided.any(), survived, steps)


def plan_choice(go_hit, go_t, hold_hit, hold_t, quorum: float = 1.0):
    """The planners' rule over ``[K]`` copies' outcomes (collided bool, steps survived int) of the
    ``go`` and ``hold`` plans: a plan is *safe* when it survives in at least a fraction ``quorum``
    of the copies (1.0: in every copy); go if ``go`` is safe, else hold if ``hold`` is safe, else
    whichever survives longer in its worst copy (ties go). Returns ``(go_ok, hold_ok, go)``
    bools."""
    # the small margin keeps e.g. quorum 0.75 of 4 copies at exactly 3 despite float rounding
    go_ok = jnp.mean(~go_hit) >= quorum - 1e-6
    hold_ok = jnp.mean(~hold_hit) >= quorum - 1e-6
    prefer_hold = hold_ok | (hold_t.min() > go_t.min())
    return go_ok, hold_ok, go_ok | ~prefer_hold


def _planned_action(env, state, params, copy_state, key, n_copies: int, steps: int, quorum: float):
    """Simulate ``go`` and ``hold`` from ``n_copies`` copies ``copy_state(k) -> EnvState`` of
    the world and choose by :func:`plan_choice`: ``(action int32, go_ok, hold_ok)``."""
    k_redraw, k_sim = jax.random.split(key)

    def one_copy(k_r, k_s):
        st = copy_state(k_r)
        return plan_outcome(env, st, GO, k_s, params, steps), plan_outcome(env, st, STOP, k_s, params, steps)

    (go_hit, go_t), (hold_hit, hold_t) = jax.vmap(one_copy)(jax.random.split(k_redraw, n_copies),
                                                            jax.random.split(k_sim, n_copies))
    go_ok, hold_ok, go = plan_choice(go_hit, go_t, hold_hit, hold_t, quorum)
    return jnp.where(go, GO, hold_action(state.ego.s)).astype(jnp.int32), go_ok, hold_ok


def planner_policy(env, params, horizon_s: float, copies: int, knows: str = "all", quorum: float = 1.0):
    """The lookahead planner (module doc) as a privileged driver policy. ``knows``: which
    internal states it is told — ``"all"`` (informed: one copy of the true state), ``"none"``
    (blind), ``"intention"`` or ``"trait"``; the rest is redrawn (:func:`redraw_internal_states`).
    A plan is safe when it survives in at least a fraction ``quorum`` of the copies."""
    steps = max(1, int(round(horizon_s / L.DT)))
    informed = knows == "all"
    n_copies = 1 if informed else int(copies)

    def policy(carry, ob, key):
        state = ob.state

        def copy_state(k):
            if informed:
                return state
            return state.replace(vehicles=redraw_internal_states(state.vehicles, k, params, knows))

        action, go_ok, hold_ok = _planned_action(env, state, params, copy_state, key, n_copies, steps, quorum)
        return carry, action, {"go_ok": go_ok, "hold_ok": hold_ok}

    return policy


def motion_planner_policy(env, params, horizon_s: float, copies: int, quorum: float = 1.0):
    """``planner_motion``: the blind planner whose copies draw every driver's internal states
    from the Bayes filter of :mod:`jaxnav.evaluate.belief` — the posterior given the motion
    seen so far — instead of the prior. Its carry holds the
    previous true state, the action taken from it and the filter's weights ``[P, N]``
    (:func:`jaxnav.evaluate.belief.initial_carry`). Extras:
    ``trait_correct`` / ``intention_correct`` ``[N]`` of the posterior's most likely state."""
    steps = max(1, int(round(horizon_s / L.DT)))
    parts = belief.particles()

    def policy(carry, ob, key):
        state = ob.state
        k_filter, k_plan = jax.random.split(key)
        log_w, extras = belief.observe(env, params, parts, carry, ob, k_filter)
        copy_state = lambda k: state.replace(vehicles=belief.draw_states(parts, params, log_w, k, state.vehicles))
        action, go_ok, hold_ok = _planned_action(env, state, params, copy_state, k_plan, int(copies), steps, quorum)
        return belief.next_carry(ob, action, log_w), action, {"go_ok": go_ok, "hold_ok": hold_ok, **extras}

    return policy


def mixed_policy(n_vehicles: int, critical_gap_s: float):
    """Per episode, ``always_go`` or ``gap`` with probability 1/2 each (drawn at the episode's
    first step and kept in the carry): the scripted ego of the identifiability run, so drivers
    meet both an ego that commits at once and one that approaches, waits and probes."""
    gap = gap_policy(n_vehicles, critical_gap_s)

    def policy(carry, ob, key):
        k_mode, k_gap = jax.random.split(key)
        mode = jnp.where(ob.episode_start, jax.random.bernoulli(k_mode).astype(jnp.int32), carry)
        _, a_gap, _ = gap(carry, ob, k_gap)
        return mode, jnp.where(mode == 1, GO, a_gap).astype(jnp.int32), {}

    return policy


def make_policy(name: str, env, params, options: PolicyOptions = PolicyOptions()):
    """``(policy, privileged)`` for a scripted policy ``name`` (one of :data:`POLICIES`, or
    ``"mixed"``: see :func:`mixed_policy`). The policy's carry is an int32 scalar."""
    if name == "always_go":
        return constant_policy(GO), False
    if name == "always_wait":
        return constant_policy(STOP), False
    if name == "gap":
        return gap_policy(env.n_vehicles, options.critical_gap_s), False
    if name == "mixed":
        return mixed_policy(env.n_vehicles, options.critical_gap_s), False
    if name in PLANNERS:
        return planner_policy(env, params, options.horizon_s, options.copies, PLANNERS[name], options.quorum), True
    if name == "planner_motion":
        return motion_planner_policy(env, params, options.horizon_s, options.copies, options.quorum), True
    raise ValueError(f"unknown policy {name!r}; choose one of {list(POLICIES)}")


# ================================================================================================
# ON THE FIXED SCENARIOS
# ================================================================================================

@functools.lru_cache(maxsize=32)
def compiled_policy(name: str, layout: str, n_vehicles: int, n_pedestrians: int, options: PolicyOptions,
                    max_steps: int):
    """jit(vmap_p(run)): (env_params [P], keys [B]) -> per-episode stats [P, B]."""
    from jaxnav.sim import make

    env = make(layout, n_vehicles=n_vehicles, n_pedestrians=n_pedestrians)

    def step_record(ob, action, extras, result):
        if name in INFERS:
            return {k: extras[k] for k in ("trait_correct", "intention_correct")}
        return _no_extras(n_vehicles)

    def run(env_params, keys):
        policy, privileged = make_policy(name, env, env_params, options)
        b = keys.shape[0]
        carry0 = belief.initial_carry(env, env_params, b) if name == "planner_motion" else jnp.zeros((b,), jnp.int32)
        stats, _ = run_scenarios(env, policy, carry0, env_params, keys, max_steps, horizon=1,
                                 step_record=step_record, privileged=privileged)
        return stats

    return jax.jit(jax.vmap(run, in_axes=(0, None)))


def evaluate_policy(name: str, episodes: int = 1000, p_aggressive=None, layout: str = "four_way",
                    pedestrians: bool | None = None, env_params=None, key=None, batch_size: int | None = None,
                    n_vehicles: int = 8, n_pedestrians: int = 4, options: PolicyOptions = PolicyOptions(),
                    devices: str | int = 1) -> EvalTable:
    """Evaluate scripted policy ``name`` on the fixed scenarios (the same keys as
    :func:`jaxnav.evaluate`), one row per ``p_aggressive`` value.

    ``env_params`` defaults to the layout's defaults; ``pedestrians`` (``True`` / ``False``)
    overrides its ``pedestrians``, ``None`` keeps it; ``p_aggressive`` (one value or a list)
    overrides its ``p_aggressive``. Prediction metrics are ``None`` (a scripted
    policy has no heads), and so are the inference metrics except for ``planner_motion``'s
    filter. ``devices`` splits the scenarios over a device
    mesh as for :func:`jaxnav.evaluate`. Raises ``ValueError`` for an unknown policy or
    layout, a probability outside [0, 1] or a bad episode count.
    """
    from jaxnav.evaluate.api import check_args, check_p
    from jaxnav.sim import make

    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose one of {list(POLICIES)}")
    check_args(episodes, layout, "none", batch_size, None)
    ps = check_p(p_aggressive)
    t0 = time.perf_counter()
    if env_params is None:
        env_params = make(layout, n_vehicles=n_vehicles, n_pedestrians=n_pedestrians).default_params
    base = with_pedestrians(env_params, pedestrians)
    if ps is None:
        ps = [float(np.asarray(base.p_aggressive))]
    batched = batched_params(base, ps)
    fn = compiled_policy(name, layout, int(n_vehicles), int(n_pedestrians), options, int(np.asarray(base.max_steps)))
    _, key_repr = eval_key(key)
    keys = scenario_keys(episodes, key)
    stats = jax.tree.map(lambda x: x[:, None], in_chunks(lambda k: fn(batched, k), keys, batch_size, devices))   # [P, 1, E]
    metrics = reduce_metrics(stats)
    seconds = time.perf_counter() - t0
    rows = []
    for i, p in enumerate(ps):
        row = dict(method=name, p_aggressive=p, layout=layout, pedestrians=bool(base.pedestrians), manipulate="none",
                   episodes=int(episodes), seeds=1, greedy=True, eval_key=key_repr, checkpoint_step=None,
                   policy_options=dataclasses.asdict(options))
        per_seed = {}
        for m in METRICS:
            if m in ("ade", "fde", "flip_frac") or (name not in INFERS and m in (
                    "trait_acc", "intention_acc", "trait_acc_near", "intention_acc_near")):
                row[f"{m}_mean"] = row[f"{m}_std"] = None
                continue
            v = float(np.asarray(metrics[m][i]).reshape(-1)[0])
            row[f"{m}_mean"], row[f"{m}_std"] = v, 0.0
            per_seed[m] = [v]
        row["per_seed"] = per_seed
        rows.append(row)
    return EvalTable(rows=rows, seconds=seconds, episode_stats=stats)
