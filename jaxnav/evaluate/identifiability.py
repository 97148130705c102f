"""Identifiability: how well internal states can be read from behaviour, with no RL at all.

:func:`heldout_accuracy` measures a supervised reader (trained by
:func:`jaxnav.learn.identify.train_isi`) on the fixed evaluation scenarios, overall and for the
vehicles that matter; :func:`trait_bayes_ceiling` is the best trait accuracy a reader of a
driver's own class parameters can reach. ``bench/headroom.py`` reports both.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.learn.identify import IdentifyConfig, near_centre, reader_modules
from jaxnav.policies import make_policy
from jaxnav.sim import driver
from jaxnav.sim import params as P
from jaxnav.sim.layout import DT, lane_arrays
from jaxnav.sim.observation import PRESENT
from jaxnav.sim.scenarios import scenario_reset_keys, scenario_step_keys

STAND_M = 0.01       # m moved in one 0.1 s step below which a vehicle counts as standing (0.1 m/s)
#: the vehicle-step groups of :func:`heldout_accuracy` (the suffixes of its keys)
GROUPS = ("", "_near", "_near_horizontal", "_near_vertical", "_near_horizontal_seen",
          "_near_vertical_front_standing", "_near_vertical_queued_standing", "_near_vertical_moving")


def standing_and_front(pos, prev_pos, present, fresh, vertical):
    """How the stop-sign lane's vehicles stand, for the split of :func:`heldout_accuracy` and
    ``research/stop_lane_cues.py``: (``standing``, ``front``), bool ``[..., N]``.

    ``pos`` / ``prev_pos`` ``[..., N, 2]`` noise-free positions (m) at this and the previous 0.1 s
    step; ``present`` ``[..., N]``; ``fresh`` ``[..., N]`` slots with no previous position of the
    same vehicle (a new vehicle, an episode start, absent before); ``vertical`` ``[N]``. Standing:
    moved under ``STAND_M``, not fresh. Front: the present vertical vehicle nearest the centre along
    the lane (which runs along y)."""
    standing = (jnp.sqrt(jnp.sum(jnp.square(pos - prev_pos), -1)) < STAND_M) & ~fresh
    along = jnp.abs(pos[..., 1])
    lane = present & vertical
    front = lane & (along <= jnp.where(lane, along, jnp.inf).min(-1, keepdims=True))
    return standing, front


def heldout_accuracy(env, env_params, params, keys, cfg: IdentifyConfig = IdentifyConfig(), max_steps=None):
    """Trait / intention accuracy of ``params`` on scenarios ``keys`` ``[E, 2]`` (reset
    ``fold_in(k, 0)``, step ``t`` ``fold_in(k, t + 1)``, as the evaluation), over the first
    episode's present vehicle-steps; ``*_near`` for vehicles within ``cfg.near_m`` of the
    intersection centre, split into ``*_near_horizontal`` (the crossing lanes the ego turns
    across) and ``*_near_vertical`` (the opposing stop-sign lane, whose drivers mostly stand at
    their line), and ``*_near_horizontal_seen``: crossing-lane vehicles near the centre that
    have been observed for at least ``cfg.seen_s`` seconds (how much of the gap is the history
    a vehicle has had time to show; not the headline measure). The stop-sign lane splits further
    as ``research/stop_lane_cues.py`` does: ``*_near_vertical_front_standing`` (the lane's front
    vehicle — nearest the centre along the lane — standing: moved under ``STAND_M`` since the
    previous observation, which is one 0.1 s step), ``*_near_vertical_queued_standing`` (a
    standing one behind it) and ``*_near_vertical_moving`` (the rest): where on that lane the
    reader fails. With ``cfg.observe_every = k`` only the steps the encoder looks at (the last of
    each k-step window from the reset) are read and counted. Returns a dict of floats and
    vehicle-step counts (``vehicle_steps*``)."""
    enc, head = reader_modules(env, cfg)
    n, a = env.n_vehicles, env.num_agents
    steps = int(np.asarray(env_params.max_steps)) if max_steps is None else int(max_steps)
    ego_policy, privileged = make_policy(cfg.ego_policy, env, env_params)
    vertical = jnp.asarray(lane_arrays(env.layout, n)["vertical"])             # [N] static
    groups = GROUPS
    seen_steps = int(round(cfg.seen_s / DT))

    k = cfg.observe_every

    def policy(c, ob, key):
        reset = ob.new_agent | ob.episode_start
        age = jnp.where(reset[1:1 + n], 0, c["age"] + 1)                       # steps observed, [N]
        # the encoder reads the last step of each k-step window (as in training), restarting a
        # slot that took a new agent at any step of the window; only those steps are counted
        pending = c["pending"] | reset
        looks = (c["t"] + 1) % k == 0
        c_new, emb = enc.apply({"params": params["encoder"]}, c["enc"], ob.obs, pending)
        c_enc = jax.tree.map(lambda x, y: jnp.where(looks, x, y), c_new, c["enc"])
        tl, il = head.apply({"params": params["isi"]}, emb[1:1 + n])
        c_pol, action, _ = ego_policy(c["pol"], ob, key)
        present = ob.obs[1:1 + n, PRESENT] > 0.5
        pos = ob.true_pos[1:1 + n]                                              # [N, 2] m, noise-free
        near = present & near_centre(pos, cfg.near_m)
        seen = near & ~vertical & (age >= seen_steps)
        standing, front = standing_and_front(pos, c["pos"], present, reset[1:1 + n] | ~c["present"], vertical)
        lane = near & vertical
        masks = dict(zip(groups, (present, near, near & ~vertical, lane, seen, lane & standing & front,
                                  lane & standing & ~front, lane & ~standing)))
        masks = {g: m & looks for g, m in masks.items()}
        ex = {"t": (tl.argmax(-1) == ob.trait), "i": (il.argmax(-1) == ob.intention), "masks": masks}
        return ({"enc": c_enc, "pol": c_pol, "age": age, "pos": pos, "present": present, "t": c["t"] + 1,
                 "pending": jnp.where(looks, False, pending)}, action, ex)

    def run(keys):
        b = keys.shape[0]
        state, ob = driver.reset(env, scenario_reset_keys(keys), env_params)
        ks = scenario_step_keys(keys, steps)
        carry = {"enc": jax.vmap(lambda _: enc.initial_carry(a))(jnp.arange(b)), "pol": jnp.zeros((b,), jnp.int32),
                 "age": jnp.zeros((b, n), jnp.int32), "pos": jnp.zeros((b, n, 2), jnp.float32),
                 "present": jnp.zeros((b, n), bool), "t": jnp.zeros((b,), jnp.int32), "pending": jnp.zeros((b, a), bool)}

        def fold(acc, t, ob, action, ex, r):
            alive = acc["alive"]
            out = {"alive": alive & ~r.done}
            for g in groups:
                w = ex["masks"][g] & alive                                   # [N], one environment
                out["n" + g] = acc["n" + g] + w.sum()
                out["t" + g] = acc["t" + g] + (ex["t"] & w).sum()
                out["i" + g] = acc["i" + g] + (ex["i"] & w).sum()
            return out

        z = jnp.zeros((b,), jnp.int32)
        acc0 = {"alive": jnp.ones((b,), bool), **{k + g: z for g in groups for k in "nti"}}
        (_, _, _, acc), _ = driver.drive(env, policy, env_params, state, ob, carry, ks, fold=fold, acc=acc0,
                                         privileged=privileged)
        return {k: v.sum() for k, v in acc.items() if k != "alive"}

    return _accuracies(jax.tree.map(int, jax.jit(run)(keys)))


def _accuracies(tot: dict) -> dict:
    """:func:`heldout_accuracy`'s result from its counts: per group of :data:`GROUPS` the vehicle
    steps ``n``, correct traits ``t`` and intentions ``i`` as accuracies (NaN without steps)."""
    ratio = lambda x, d: x / d if d else float("nan")
    out = {}
    for g in GROUPS:
        out["trait_acc" + g] = ratio(tot["t" + g], tot["n" + g])
        out["intention_acc" + g] = ratio(tot["i" + g], tot["n" + g])
        out["vehicle_steps" + g] = tot["n" + g]
    return out


CUES = ("desired_speed", "min_gap", "intention")


def trait_bayes_ceiling(env_params, cues=CUES, samples: int = 1_000_000, seed: int = 0) -> float:
    """The best trait accuracy a reader of a driver's own motion can reach: its class parameters.

    Draws ``samples`` drivers from the simulator's class model (trait ~ Bernoulli(p_aggressive),
    intention | trait from ``p_yield_*``, desired speed ~ N(``DESIRED_SPEED_MEAN[t, i]``,
    ``DESIRED_SPEED_STD``), minimum gap ~ U(``MIN_GAP_LOW[t, i]``, + ``MIN_GAP_WIDTH``); the
    constants of :mod:`jaxnav.sim.params`) and classifies each by the Bayes rule on the ``cues``
    it is given *exactly* — any of ``"desired_speed"``, ``"min_gap"``, ``"intention"`` (an
    unobserved intention is marginalised). A driver's own motion shows these only partly (a
    cruising speed, a gap kept in a queue, a slow-down for the ego), so a reader of it gets the
    trait right at most this often. (Other agents can add a cue: an aggressive vertical driver
    starts only when the first coming vehicle of each horizontal lane is conservative.)
    Host-side numpy (an analysis, not compiled code); deterministic for a given ``seed``.
    Returns the accuracy (float in [0.5, 1]).
    """
    unknown = set(cues) - set(CUES)
    if unknown:
        raise ValueError(f"unknown cue(s) {sorted(unknown)}; choose from {CUES}")
    p_aggr = float(np.asarray(env_params.p_aggressive))
    p_yield = np.array([float(np.asarray(env_params.p_yield_conservative)),
                        float(np.asarray(env_params.p_yield_aggressive))])           # [trait]
    rng = np.random.default_rng(seed)
    trait = (rng.random(samples) < p_aggr).astype(int)
    intention = (rng.random(samples) >= p_yield[trait]).astype(int)                  # 1 = not yield
    mean, low = np.asarray(P.DESIRED_SPEED_MEAN, np.float64), np.asarray(P.MIN_GAP_LOW, np.float64)
    v_des = rng.normal(mean[trait, intention], P.DESIRED_SPEED_STD)
    gap = low[trait, intention] + P.MIN_GAP_WIDTH * rng.random(samples)

    def joint(t, i):                                  # p(trait=t, intention=i, observed cues)
        p = (p_aggr if t else 1.0 - p_aggr) * (1.0 - p_yield[t] if i else p_yield[t])
        like = np.full(samples, p)
        if "desired_speed" in cues:
            like = like * np.exp(-0.5 * np.square((v_des - mean[t, i]) / P.DESIRED_SPEED_STD))
        if "min_gap" in cues:
            like = like * ((gap >= low[t, i]) & (gap <= low[t, i] + P.MIN_GAP_WIDTH))
        return like

    if "intention" in cues:
        score = [np.where(intention == 1, joint(t, 1), joint(t, 0)) for t in (0, 1)]
    else:
        score = [joint(t, 0) + joint(t, 1) for t in (0, 1)]
    return float(np.mean((score[1] > score[0]) == (trait == 1)))
