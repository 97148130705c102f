"""Privileged lookahead planners: simulate ``go`` and ``hold`` ahead from copies of the true
state, with the drivers' internal states known, redrawn from the prior, known in part, or drawn
from the motion filter's posterior (:mod:`jaxnav.policies.belief`).
"""

from __future__ import annotations


import jax
import jax.numpy as jnp

from jaxnav.policies import belief
from jaxnav.policies.belief import p_aggressive_given_intention
from jaxnav.policies.scripted import GO, STOP, hold_action
from jaxnav.sim import drivers
from jaxnav.sim import layout as L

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
        # both plans in one batched scan (one simulator step in the program, not two), same keys
        return jax.vmap(lambda plan: plan_outcome(env, st, plan, k_s, params, steps))(jnp.asarray([GO, STOP]))

    hit, survived = jax.vmap(one_copy)(jax.random.split(k_redraw, n_copies), jax.random.split(k_sim, n_copies))
    (go_hit, hold_hit), (go_t, hold_t) = hit.T, survived.T                 # [K, 2] -> [K] each
    go_ok, hold_ok, go = plan_choice(go_hit, go_t, hold_hit, hold_t, quorum)
    return jnp.where(go, GO, hold_action(state.ego.s)).astype(jnp.int32), go_ok, hold_ok


#: told-intention flips: a planner told the intentions is told yielding drivers do not yield
#: (``yield2not``) or the reverse (``not2yield``), each eligible driver with probability 0.5
INTENTION_FLIPS = ("yield2not", "not2yield")


def flip_intentions(vehicles, key, mode: str, fraction: float = 0.5):
    """The intentions a planner is told, flipped: each present vehicle that yields
    (``yield2not``) or does not (``not2yield``) told the other with probability ``fraction``
    (one uniform per slot from ``key``). Returns ``(vehicles, eligible [N], flipped [N])``."""
    if mode not in INTENTION_FLIPS:
        raise ValueError(f"unknown intention flip {mode!r}; choose one of {list(INTENTION_FLIPS)}")
    eligible = vehicles.active & ((vehicles.intention == 0) if mode == "yield2not" else (vehicles.intention == 1))
    flipped = eligible & (jax.random.uniform(key, vehicles.intention.shape) < fraction)
    return vehicles.replace(intention=jnp.where(flipped, 1 - vehicles.intention, vehicles.intention)), eligible, flipped


def planner_policy(env, params, horizon_s: float, copies: int, knows: str = "all", quorum: float = 1.0,
                   manipulate: str = "none"):
    """The lookahead planner (module doc) as a privileged driver policy. ``knows``: which
    internal states it is told — ``"all"`` (informed: one copy of the true state), ``"none"``
    (blind), ``"intention"`` or ``"trait"``; the rest is redrawn (:func:`redraw_internal_states`).
    A plan is safe when it survives in at least a fraction ``quorum`` of the copies.

    ``manipulate`` (:data:`INTENTION_FLIPS`, for a planner told the intentions): the planner is
    told flipped intentions (:func:`flip_intentions`); its carry is then the scenario's key
    (``[2]`` uint32, constant over the episode), so each vehicle slot keeps its draw, and its
    extras carry ``flip_eligible`` / ``flipped`` ``[N]``. Otherwise the carry is not read."""
    steps = max(1, int(round(horizon_s / L.DT)))
    informed = knows == "all"
    n_copies = 1 if informed else int(copies)
    if manipulate != "none" and knows not in ("all", "intention"):
        raise ValueError(f"manipulate={manipulate!r} needs a planner told the intentions, not knows={knows!r}")

    def policy(carry, ob, key):
        state = ob.state
        told = state.vehicles
        extras = {}
        if manipulate != "none":
            told, eligible, flipped = flip_intentions(told, carry, manipulate)
            extras = {"flip_eligible": eligible, "flipped": flipped}

        def copy_state(k):
            if informed:
                return state.replace(vehicles=told)
            return state.replace(vehicles=redraw_internal_states(told, k, params, knows))

        action, go_ok, hold_ok = _planned_action(env, state, params, copy_state, key, n_copies, steps, quorum)
        return carry, action, {"go_ok": go_ok, "hold_ok": hold_ok, **extras}

    return policy


def motion_planner_policy(env, params, horizon_s: float, copies: int, quorum: float = 1.0, decision_interval: int = 1):
    """``planner_motion``: the blind planner whose copies draw every driver's internal states
    from the Bayes filter of :mod:`jaxnav.policies.belief` — the posterior given the motion
    seen so far — instead of the prior. Its carry holds the
    previous true state, the action taken from it and the filter's weights ``[P, N]``
    (:func:`jaxnav.policies.belief.initial_carry`). With ``decision_interval`` k > 1 it sees
    every k-th state and its filter scores k-step predictions. Extras:
    ``trait_correct`` / ``intention_correct`` ``[N]`` of the posterior's most likely state."""
    steps = max(1, int(round(horizon_s / L.DT)))
    parts = belief.particles()

    def policy(carry, ob, key):
        state = ob.state
        k_filter, k_plan = jax.random.split(key)
        log_w, extras = belief.observe(env, params, parts, carry, ob, k_filter, int(decision_interval))
        copy_state = lambda k: state.replace(vehicles=belief.draw_states(parts, params, log_w, k, state.vehicles))
        action, go_ok, hold_ok = _planned_action(env, state, params, copy_state, k_plan, int(copies), steps, quorum)
        return belief.next_carry(ob, action, log_w), action, {"go_ok": go_ok, "hold_ok": hold_ok, **extras}

    return policy
