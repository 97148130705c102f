"""The paper's metrics (§VIII-B) as pure functions of per-step records.

Per scenario: :func:`init_stats` zero accumulators, :func:`update_stats` folds one step (pure,
``lax.scan``-able), :func:`episode_stats` scans it over a ``[T, ...]`` record; over scenarios
and seeds: :func:`reduce_metrics` turns per-episode accumulators into rates, time to completion,
inference accuracies, ADE/FDE and the diagnostic fractions. Only the first episode of a
scenario counts (the simulator auto-resets after it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.sim import layout as L

#: what the ego collided with, per episode (see :func:`update_stats`): a pedestrian, a vehicle
#: of the opposing stop-sign lane, a crossing-lane vehicle that intends to yield / not to yield
HIT_KINDS = ("hit_pedestrian", "hit_stop_sign", "hit_yielder", "hit_non_yielder")
#: the rate metric of each kind (``collision_pedestrian_rate``, ...), in HIT_KINDS order
HIT_RATES = tuple(f"collision_{k[len('hit_'):]}_rate" for k in HIT_KINDS)
METRICS = ("completion_rate", "collision_rate", "timeout_rate", "time_to_completion", "trait_acc",
           "intention_acc", "trait_acc_near", "intention_acc_near", "ade", "fde", "aggr_frac", "flip_frac",
           *HIT_RATES, "discounted_return")
#: m, the radius around the intersection centre (the ego's conflict point) of the ``*_near``
#: accuracies (as in :mod:`jaxnav.learn.identify`)
NEAR_M = 30.0
#: the discount per second of ``discounted_return``: the default config's ``ppo.gamma_per_s``, so
#: that every policy is scored by the objective jaxnav's learners maximise (the paper's reward
#: of :mod:`jaxnav.sim.env`, discounted per simulator step by ``0.95 ** 0.1``)
RETURN_GAMMA_PER_S = 0.95
RETURN_GAMMA_STEP = RETURN_GAMMA_PER_S ** L.DT



def init_stats(num_agents: int, n_vehicles: int, horizon: int) -> dict:
    """Zero accumulators of one scenario (see :func:`update_stats`)."""
    i0 = jnp.zeros((), jnp.int32)
    f0 = jnp.zeros((), jnp.float32)
    b0 = jnp.zeros((), bool)
    return dict(
        alive=jnp.ones((), bool), goal=b0, collision=b0, timeout=b0, steps=i0,
        vehicle_steps=i0, trait_correct=i0, intention_correct=i0,
        vehicle_steps_near=i0, trait_correct_near=i0, intention_correct_near=i0,
        entered=i0, entered_aggressive=i0, pedestrian_steps=i0,
        ade_sum=f0, ade_count=i0, fde_sum=f0, fde_count=i0,
        flip_eligible=i0, flipped=i0, flipped_other=i0, return_sum=f0,
        **{k: b0 for k in HIT_KINDS},
        # ring buffer of the last T_f predictions (made at step u: slot u % T_f) and whether the
        # agent each was about is still the same, present agent in the same episode
        pred=jnp.zeros((horizon, num_agents, horizon, 2), jnp.float32),
        pred_valid=jnp.zeros((horizon, num_agents), bool),
    )


def update_stats(stats: dict, rec: dict, t) -> dict:
    """Fold step ``t`` (int, counted from the reset) of one scenario into its accumulators.
    Pure; ``lax.scan``-able (keep ``t`` unbatched under ``vmap``: it indexes a ring buffer).

    ``rec`` describes observation ``t`` (what the agent saw and was labelled with) and the
    transition taken from it:

    * ``done``, ``goal``, ``collision``, ``timeout``: bool scalars of the transition; optional
      ``sim_steps`` int, the simulator steps it took (a decision interval; default 1); optional
      ``reward`` float, the transition's reward (over a decision interval, its steps' rewards
      discounted per step by :data:`RETURN_GAMMA_STEP`), summed into ``return_sum`` discounted
      from the episode's start;
    * ``present`` bool ``[A]`` and ``new_agent`` bool ``[A]`` of observation ``t``;
    * ``trait`` int ``[N]``; ``trait_correct``, ``intention_correct`` bool ``[N]`` (inference at t);
    * ``true_pos`` ``[A, 2]`` noise-free positions at t; optional ``mu`` ``[A, T_f, 2]`` predicted
      positions at t+1..t+T_f (with-ego head);
    * optional ``flip_eligible`` bool ``[N]`` (the manipulation may flip this vehicle: read as
      conservative for ``cons2aggr``, aggressive for ``aggr2cons``, yielding for ``yield2not``, not
      yielding for ``not2yield``) and ``flipped`` bool ``[N]`` (the state the policy read differs
      from the unmanipulated one);
    * optional ``contact`` bool ``[A]`` (the slots the ego's footprint overlapped on the
      transition), ``intention`` int ``[N]`` of observation ``t`` and ``vertical`` bool ``[N]``
      (the vehicle slots of the opposing stop-sign lane): with them the episode's collision is
      attributed to what the ego hit (``hit_*``, :data:`HIT_KINDS`; several at once are possible).

    Besides outcomes and ``steps`` (simulator steps, for the time to completion) it counts present
    vehicle-steps and correct inferences (all, and ``*_near`` those of vehicles within
    :data:`NEAR_M` of the intersection centre by ``true_pos``),
    vehicles entering (``new_agent``) and the aggressive among them, present pedestrian-steps,
    scored predictions and their summed errors, eligible / flipped vehicle-steps and flips of
    ineligible vehicles (``flipped_other``, always 0 for a correct manipulation).

    Only the first episode counts: a step is counted while no earlier transition ended the
    episode (the ending step itself counts). A prediction made at ``t`` for horizon ``h`` is
    scored at ``t + h`` when that slot held the same agent throughout (present, no
    ``new_agent``), the episode had not ended before ``t + h``, and the slot is not the ego.
    """
    alive = stats["alive"]
    n = rec["trait"].shape[0]
    present = rec["present"].astype(bool)
    new = rec["new_agent"].astype(bool)
    veh = present[1:1 + n]
    a_i = alive.astype(jnp.int32)
    out = dict(stats)
    out["goal"] = stats["goal"] | (alive & rec["goal"])
    out["collision"] = stats["collision"] | (alive & rec["collision"])
    out["timeout"] = stats["timeout"] | (alive & rec["timeout"])
    out["steps"] = stats["steps"] + a_i * rec.get("sim_steps", 1)
    if "reward" in rec:
        discount = jnp.power(jnp.float32(RETURN_GAMMA_STEP), stats["steps"].astype(jnp.float32))
        out["return_sum"] = stats["return_sum"] + jnp.where(alive, discount * rec["reward"], 0.0)
    out["vehicle_steps"] = stats["vehicle_steps"] + a_i * veh.sum()
    out["trait_correct"] = stats["trait_correct"] + a_i * (rec["trait_correct"] & veh).sum()
    out["intention_correct"] = stats["intention_correct"] + a_i * (rec["intention_correct"] & veh).sum()
    near = veh & (jnp.sqrt(jnp.sum(jnp.square(rec["true_pos"][1:1 + n]), -1)) < NEAR_M)
    out["vehicle_steps_near"] = stats["vehicle_steps_near"] + a_i * near.sum()
    out["trait_correct_near"] = stats["trait_correct_near"] + a_i * (rec["trait_correct"] & near).sum()
    out["intention_correct_near"] = stats["intention_correct_near"] + a_i * (rec["intention_correct"] & near).sum()
    entered = veh & new[1:1 + n]
    out["entered"] = stats["entered"] + a_i * entered.sum()
    out["entered_aggressive"] = stats["entered_aggressive"] + a_i * (entered & (rec["trait"] == 1)).sum()
    out["pedestrian_steps"] = stats["pedestrian_steps"] + a_i * present[1 + n:].sum()
    if "flipped" in rec:
        out["flip_eligible"] = stats["flip_eligible"] + a_i * (rec["flip_eligible"] & veh).sum()
        out["flipped"] = stats["flipped"] + a_i * (rec["flipped"] & rec["flip_eligible"] & veh).sum()
        out["flipped_other"] = stats["flipped_other"] + a_i * (rec["flipped"] & ~rec["flip_eligible"] & veh).sum()
    if "mu" in rec:
        out.update(_fold_predictions(stats, rec, t, present, new, alive))
    if "contact" in rec:
        out.update(_fold_hits(stats, rec, alive, n))
    out["alive"] = alive & ~rec["done"]
    return out


def _fold_predictions(stats: dict, rec: dict, t, present, new, alive) -> dict:
    """:func:`update_stats`' prediction accumulators after step ``t``: the predictions that come
    due at ``t`` scored (``ade_*``, ``fde_*``) and ``rec["mu"]`` stored in the ring buffer."""
    out = {}
    # ring buffer: the prediction made at step u lives in slot u % T_f
    pred, ring_valid = stats["pred"], stats["pred_valid"]
    horizon = pred.shape[0]
    j = jnp.arange(horizon)
    slots = (t - 1 - j) % horizon                                      # made j+1 steps ago
    pv = ring_valid[slots] & present[None] & ~new[None] & alive        # [T_f, A]
    at_t = pred[slots, :, j]                                           # [T_f, A, 2] (h = j+1)
    err = jnp.sqrt(jnp.sum(jnp.square(at_t - rec["true_pos"][None]), -1))
    out["ade_sum"] = stats["ade_sum"] + jnp.sum(jnp.where(pv, err, 0.0))
    out["ade_count"] = stats["ade_count"] + pv.sum()
    out["fde_sum"] = stats["fde_sum"] + jnp.sum(jnp.where(pv[-1], err[-1], 0.0))
    out["fde_count"] = stats["fde_count"] + pv[-1].sum()
    not_ego = jnp.arange(present.shape[0]) > 0
    w = t % horizon                                  # = slots[-1]: the oldest, now used up
    out["pred"] = jax.lax.dynamic_update_index_in_dim(pred, rec["mu"].astype(jnp.float32), w, 0)
    out["pred_valid"] = jax.lax.dynamic_update_index_in_dim(pv[slots], present & not_ego & alive, w, 0)
    return out


def _fold_hits(stats: dict, rec: dict, alive, n: int) -> dict:
    """:func:`update_stats`' ``hit_*`` flags (:data:`HIT_KINDS`) after a transition: what the ego's
    footprint overlapped (``rec["contact"]``) when the transition was a collision."""
    c = rec["contact"].astype(bool) & rec["collision"] & alive               # [A]
    cv, vert, not_yield = c[1:1 + n], rec["vertical"].astype(bool), rec["intention"] == 1
    hits = (c[1 + n:].any(), (cv & vert).any(), (cv & ~vert & ~not_yield).any(), (cv & ~vert & not_yield).any())
    return {k: stats[k] | h for k, h in zip(HIT_KINDS, hits)}


def episode_stats(records: dict, horizon: int | None = None) -> dict:
    """Accumulators of one scenario from a time-major record ``{field: [T, ...]}`` (see
    :func:`update_stats`); ``vmap`` it over episodes. The prediction buffers are dropped."""
    num_agents = records["present"].shape[1]
    n = records["trait"].shape[1]
    if horizon is None:
        horizon = records["mu"].shape[2] if "mu" in records else 1
    stats0 = init_stats(num_agents, n, horizon)
    T = records["present"].shape[0]
    stats, _ = jax.lax.scan(lambda s, x: (update_stats(s, x[0], x[1]), None), stats0,
                            (records, jnp.arange(T)))
    return public_stats(stats)


def public_stats(stats: dict) -> dict:
    """The accumulators without the prediction ring buffers (what an evaluation keeps)."""
    return {k: v for k, v in stats.items() if k not in ("pred", "pred_valid")}


def _ratio(num, den):
    num, den = np.asarray(num, np.float64), np.asarray(den, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def _near(s: dict, key: str):
    if key not in s:          # accumulators written before the near counts existed
        return np.full(np.shape(s["goal"])[:-1], np.nan)
    return _ratio(s[key].sum(-1), s["vehicle_steps_near"].sum(-1))


def reduce_metrics(stats: dict, dt: float = L.DT) -> dict:
    """Per-episode accumulators (leaves ``[..., E]`` over ``E`` episodes) -> metrics ``[...]``.

    Rates are fractions of the ``E`` episodes; ``time_to_completion`` (s) averages
    ``steps * dt`` over completed episodes only (``nan`` if none); accuracies pool all present
    vehicle-steps (``*_near``: of vehicles within :data:`NEAR_M` of the centre); ADE/FDE pool all scored predictions; ``aggr_frac`` pools entered vehicles;
    ``flip_frac`` pools eligible vehicle-steps; ``collision_<kind>_rate`` the fraction of
    episodes whose collision hit a pedestrian / a stop-sign-lane vehicle / a crossing yielder /
    a crossing non-yielder (``nan`` for accumulators without the ``hit_*`` counts);
    ``discounted_return`` the mean over episodes of the first episode's return discounted at
    :data:`RETURN_GAMMA_PER_S` (``nan`` for accumulators without ``return_sum``). A ratio with
    nothing to count is ``nan``.
    """
    s = {k: np.asarray(v) for k, v in stats.items()}
    goal, coll, tout = s["goal"].astype(bool), s["collision"].astype(bool), s["timeout"].astype(bool)
    e = goal.shape[-1]
    steps = s["steps"].astype(np.float64)
    return {
        "completion_rate": goal.sum(-1) / e,
        "collision_rate": coll.sum(-1) / e,
        "timeout_rate": tout.sum(-1) / e,
        "unfinished_rate": (~(goal | coll | tout)).sum(-1) / e,
        "time_to_completion": _ratio((steps * goal).sum(-1) * dt, goal.sum(-1)),
        "trait_acc": _ratio(s["trait_correct"].sum(-1), s["vehicle_steps"].sum(-1)),
        "intention_acc": _ratio(s["intention_correct"].sum(-1), s["vehicle_steps"].sum(-1)),
        "trait_acc_near": _near(s, "trait_correct_near"),
        "intention_acc_near": _near(s, "intention_correct_near"),
        "ade": _ratio(s["ade_sum"].sum(-1), s["ade_count"].sum(-1)),
        "fde": _ratio(s["fde_sum"].sum(-1), s["fde_count"].sum(-1)),
        "aggr_frac": _ratio(s["entered_aggressive"].sum(-1), s["entered"].sum(-1)),
        "flip_frac": _ratio(s["flipped"].sum(-1), s["flip_eligible"].sum(-1)),
        **{rate: (s[k].astype(bool).sum(-1) / e if k in s else np.full(goal.shape[:-1], np.nan))
           for k, rate in zip(HIT_KINDS, HIT_RATES)},
        "discounted_return": (s["return_sum"].astype(np.float64).mean(-1) if "return_sum" in s
                              else np.full(goal.shape[:-1], np.nan)),
    }
