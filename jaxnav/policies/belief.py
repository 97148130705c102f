"""A Bayes filter over every driver's internal state, read from its motion alone.

What could a reader who knows the simulator's driver model *exactly* infer about each driver's
trait and intention from the motion it has seen? This module answers it with a particle filter
per vehicle slot, for the privileged ``planner_motion`` (:mod:`jaxnav.policies`) and
as the identifiability a learned inference network could at best approach.

**Particles.** Per slot, the same ``P = 4 x K`` fixed hypotheses (:func:`particles`): for each
class (trait, intention), ``K`` (desired speed, minimum gap) pairs at the class's quantiles — the
desired-speed normal at ``(k + 1/2) / K``, the minimum-gap uniform at a permuted quantile (a
Latin hypercube), both through :func:`jaxnav.sim.drivers.sample_drivers`, so they follow the
simulator's class tables. A slot's prior weights (:func:`prior_log_weights`) are the class
prior ``P(trait) P(intention | trait)`` of the world's params, uniform within a class.

**Likelihood.** The IIDM is deterministic given the state and the ego's action, so each
hypothesis predicts the slot's next speed and its vertical-lane ``stopped`` / ``committed``
flags exactly: one :meth:`~jaxnav.sim.env.IntersectionEnv.simulate` transition of the previous
true state with the hypothesis in place (:func:`update`). A horizontal driver's motion depends
on no other driver's internal state, so one transition with every horizontal slot set to its
hypothesis serves them all; a vertical driver's crossing decision reads the horizontal drivers'
traits, so a second transition sets only the vertical slots. In each, the slots not under
test hold their *believed* driver — the most likely hypothesis of the weights before the step,
never the true internal state — so the filter reads the true physical state only. The
mismatch is scored as Gaussian speed noise of std :data:`SPEED_NOISE` per step (0.05 m/s,
i.e. 0.5 m/s^2 of acceleration: the grid's hypotheses never match a driver's continuous
desired speed and gap exactly, and a sharper likelihood would let that mismatch outvote the
class evidence) and a flag that disagrees with probability :data:`FLAG_ERROR`. A slot that
took a new vehicle, or is empty, restarts from the prior.

**Decisions every k steps.** A reader that sees every ``k``-th state (a policy deciding every
``k`` simulator steps, its action held) scores one ``k``-step prediction of each hypothesis
instead (``steps = k``): the transition applied ``k`` times with the action held, the speed
noise widened to ``SPEED_NOISE * sqrt(k)``, so that a constant acceleration mismatch gathers the
same evidence per second as ``k`` one-step updates would.

Shapes: weights are ``[P, N]`` log-probabilities normalised over ``P`` per slot.
"""

from __future__ import annotations

import statistics

import chex
import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jax.scipy.stats import norm

from jaxnav.sim import drivers
from jaxnav.sim import layout as L

K_PER_CLASS = 8         # hypotheses per (trait, intention) class
SPEED_NOISE = 0.05      # m/s per 0.1 s step: std of the Gaussian speed likelihood
FLAG_ERROR = 0.01       # probability that a vertical driver's stopped / committed flag disagrees
CLASSES = ((0, 0), (0, 1), (1, 0), (1, 1))     # (trait, intention), the particles' class order


def particles(k: int = K_PER_CLASS) -> dict:
    """The ``P = 4 k`` hypotheses as numpy arrays ``[P]``: ``trait``, ``intention`` (int32),
    ``z`` (the desired speed's standard-normal quantile) and ``u`` (the minimum gap's uniform
    quantile), class-major in :data:`CLASSES` order."""
    q = (np.arange(k) + 0.5) / k
    z = np.asarray([statistics.NormalDist().inv_cdf(x) for x in q], np.float32)   # host constants
    u = q[(np.arange(k) * 3 + 1) % k] if k > 1 else q     # a fixed permutation: a Latin hypercube
    trait = np.repeat([c[0] for c in CLASSES], k).astype(np.int32)
    intention = np.repeat([c[1] for c in CLASSES], k).astype(np.int32)
    return dict(trait=trait, intention=intention, z=np.tile(z, 4), u=np.tile(u, 4).astype(np.float32))


def particle_drivers(parts: dict, params):
    """``(trait, intention, v_des, s0)`` ``[P]`` of the hypotheses under ``params`` (the class
    tables of :func:`jaxnav.sim.drivers.sample_drivers`; uniforms outside [0, 1] pin its class
    draws to the hypothesis' class)."""
    u_trait = jnp.where(parts["trait"] == 1, -1.0, 2.0)
    u_intent = jnp.where(parts["intention"] == 1, 2.0, -1.0)
    return drivers.sample_drivers(u_trait, u_intent, jnp.asarray(parts["z"]), jnp.asarray(parts["u"]), params)


def prior_log_weights(parts: dict, params, n: int) -> jax.Array:
    """``[P, n]`` log prior: ``log P(trait) + log P(intention | trait) - log K``."""
    trait, intention = jnp.asarray(parts["trait"]), jnp.asarray(parts["intention"])
    p_aggr = jnp.where(trait == 1, params.p_aggressive, 1.0 - params.p_aggressive)
    p_yield = jnp.where(trait == 1, params.p_yield_aggressive, params.p_yield_conservative)
    p_int = jnp.where(intention == 0, p_yield, 1.0 - p_yield)
    k = trait.shape[0] // 4
    logp = jnp.log(jnp.maximum(p_aggr * p_int, 1e-12)) - jnp.log(float(k))
    logp = logp - logsumexp(logp)
    return jnp.broadcast_to(logp[:, None], (trait.shape[0], n))


def with_hypotheses(vehicles, hyp, replace):
    """``vehicles`` with slots ``replace`` (bool ``[N]``) given the hypothesis ``hyp``
    ``(trait, intention, v_des, s0)``, each ``[N]``."""
    trait, intention, v_des, s0 = hyp
    pick = lambda h, t: jnp.where(replace, h, t)
    return vehicles.replace(trait=pick(trait, vehicles.trait), intention=pick(intention, vehicles.intention),
                            v_des=pick(v_des, vehicles.v_des), s0=pick(s0, vehicles.s0))


def advance(env, key, state, action, params, steps: int = 1):
    """``state`` after ``steps`` simulator transitions with ``action`` held (static ``steps``;
    one transition uses ``key`` itself, several its ``split(key, steps)``)."""
    if steps == 1:
        return env.simulate(key, state, action, params)[0]
    one = lambda s, k: (env.simulate(k, s, action, params)[0], None)
    return jax.lax.scan(one, state, jax.random.split(key, steps))[0]


def update(env, params, parts: dict, log_w, prev_state, prev_action, state, new_vehicle, key, steps: int = 1):
    """The posterior after ``steps`` transitions ``prev_state --prev_action--> state``.

    Args:
      log_w: ``[P, N]`` weights before it. prev_state, state: true EnvStates (unbatched).
      new_vehicle: bool ``[N]``, slots that took a new vehicle in the transitions.
      key: any key (the drivers' dynamics draw nothing).
      steps: simulator steps between ``prev_state`` and ``state`` (static; the action held).
    Returns:
      ``[P, N]`` normalised log weights; new and empty slots hold the prior.
    """
    n = env.n_vehicles
    chex.assert_shape(log_w, (len(parts["trait"]), n))
    vertical = jnp.asarray(L.lane_arrays(env.layout, n)["vertical"])          # static
    hyp = particle_drivers(parts, params)                          # 4 x [P]

    # the other lanes' drivers in each transition: believed, not true (the most likely hypothesis)
    best = jnp.argmax(log_w, axis=0)                                # [N]
    believed = with_hypotheses(prev_state.vehicles, tuple(x[best] for x in hyp), jnp.ones_like(vertical))

    def predict(h):                                                 # h: 4 scalars -> next vehicles
        h_n = tuple(jnp.broadcast_to(x, (n,)) for x in h)
        out = []
        for replace in (~vertical, vertical):
            st = prev_state.replace(vehicles=with_hypotheses(believed, h_n, replace))
            out.append(advance(env, key, st, prev_action, params, steps).vehicles)
        pick = lambda a, b: jnp.where(vertical, b, a)
        return pick(out[0].v, out[1].v), pick(out[0].stopped, out[1].stopped), pick(out[0].committed, out[1].committed)

    v, stopped, committed = jax.vmap(predict)(hyp)                  # [P, N]
    obs = state.vehicles
    ll = norm.logpdf(v, obs.v[None], SPEED_NOISE * float(np.sqrt(steps)))
    flag_ll = jnp.log(FLAG_ERROR)
    ll = ll + jnp.where(stopped != obs.stopped[None], flag_ll, 0.0) + jnp.where(committed != obs.committed[None], flag_ll, 0.0)
    seen = prev_state.vehicles.active & obs.active & ~new_vehicle
    log_w = log_w + jnp.where(seen[None], ll, 0.0)
    log_w = log_w - logsumexp(log_w, axis=0, keepdims=True)
    return jnp.where(seen[None], log_w, prior_log_weights(parts, params, n))


def class_posterior(parts: dict, log_w) -> tuple[jax.Array, jax.Array]:
    """``(P(aggressive), P(not yield))`` per slot ``[N]`` from the weights ``[P, N]``."""
    w = jnp.exp(log_w)
    return (w * (jnp.asarray(parts["trait"]) == 1)[:, None]).sum(0), (w * (jnp.asarray(parts["intention"]) == 1)[:, None]).sum(0)


def draw_states(parts: dict, params, log_w, key, vehicles):
    """``vehicles`` with every slot's trait, intention, desired speed and minimum gap drawn from
    its posterior (one hypothesis per slot, independently)."""
    idx = jax.random.categorical(key, log_w.T, axis=-1)             # [N]
    hyp = tuple(x[idx] for x in particle_drivers(parts, params))
    return with_hypotheses(vehicles, hyp, jnp.ones_like(vehicles.active))


# ================================================================================================
# THE FILTER BESIDE A DRIVER
# ================================================================================================

def initial_carry(env, params, b: int) -> dict:
    """The filter's carry for ``b`` scenarios: ``prev`` (the true state of the last step),
    ``action`` (the ego's action from it) and ``log_w`` ``[b, P, N]``; zeros, which the first
    step of an episode replaces by the prior (:func:`observe`)."""
    shapes = jax.eval_shape(lambda k: env.reset(k, params)[1], jax.random.PRNGKey(0))
    prev = jax.tree.map(lambda s: jnp.zeros((b,) + s.shape, s.dtype), shapes)
    return {"prev": prev, "action": jnp.zeros((b,), jnp.int32),
            "log_w": jnp.zeros((b, len(particles()["trait"]), env.n_vehicles))}


def observe(env, params, parts: dict, carry: dict, ob, key, steps: int = 1):
    """The posterior at privileged observation ``ob`` (one scenario), from :func:`initial_carry`'s
    carry of the decision before, ``steps`` simulator steps earlier (the prior at an episode's
    start). Returns ``(log_w [P, N],
    extras)``: ``p_conservative``, and ``trait_correct`` / ``intention_correct`` ``[N]`` of the
    posterior's most likely state. After acting, the next carry is :func:`next_carry`."""
    n = env.n_vehicles
    log_w = update(env, params, parts, carry["log_w"], carry["prev"], carry["action"], ob.state,
                   ob.new_agent[1:1 + n], key, steps)
    log_w = jnp.where(ob.episode_start, prior_log_weights(parts, params, n), log_w)
    p_aggr, p_not_yield = class_posterior(parts, log_w)
    veh = ob.state.vehicles
    return log_w, {"p_conservative": 1.0 - p_aggr, "trait_correct": (p_aggr > 0.5) == (veh.trait == 1),
                   "intention_correct": (p_not_yield > 0.5) == (veh.intention == 1)}


def next_carry(ob, action, log_w) -> dict:
    """The carry :func:`observe` takes at the next decision; ``action`` is the one the ego
    executes from ``ob`` (a policy whose action is overridden replaces ``carry["action"]``)."""
    return {"prev": ob.state, "action": action, "log_w": log_w}


def p_aggressive_given_intention(yields, p_aggressive, p_yield_conservative, p_yield_aggressive):
    """Bayes: P(aggressive | the driver yields (``yields`` True) or not), prior ``p_aggressive``."""
    like_aggr = jnp.where(yields, p_yield_aggressive, 1.0 - p_yield_aggressive)
    like_cons = jnp.where(yields, p_yield_conservative, 1.0 - p_yield_conservative)
    num = p_aggressive * like_aggr
    return num / jnp.maximum(num + (1.0 - p_aggressive) * like_cons, 1e-12)
