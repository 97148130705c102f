"""Scripted policies and privileged planners: the yardstick learned methods are judged against.

Each is an ordinary driver policy ``policy(carry, ob, key) -> (carry, action, extras)``
(:mod:`jaxnav.sim.driver`) and runs on exactly the evaluation's fixed scenarios
(:func:`jaxnav.evaluate.baselines.evaluate_policy`), so its rows sit beside a trained method's in one :class:`EvalTable`.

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
                   (:mod:`jaxnav.policies.belief`) instead of the prior: the best a reader of the
                   motion who knows the driver model exactly can do. Its inference metrics are
                   the posterior's most likely trait and intention.
``planner_motion_prior``  ``planner_motion`` whose model of the world (the filter's prior, the
                   copies' redraws and spawns) keeps p(Aggressive) ``prior_p_aggressive`` (0.5, the
                   training prior) whatever the world's: what knowing the test world's prior is
                   worth to it.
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

import jax.numpy as jnp

from jaxnav.policies import belief  # noqa: F401 (the motion filter)
from jaxnav.policies.planners import (INTENTION_FLIPS, flip_intentions, motion_planner_policy, plan_choice,  # noqa: F401
                                      plan_outcome, planner_policy, redraw_internal_states)
from jaxnav.policies.scripted import (CREEP, GO, STOP, approach_action, constant_policy, gap_policy,  # noqa: F401
                                      hold_action, mixed_policy)

PLANNERS = {"planner_informed": "all", "planner_blind": "none", "planner_knows_intention": "intention",
            "planner_knows_trait": "trait"}   # name -> which internal states the planner knows
POLICIES = ("always_go", "always_wait", "gap") + tuple(PLANNERS) + ("planner_motion", "planner_motion_prior")
INFERS = ("planner_motion", "planner_motion_prior")   # policies whose extras carry inferred states (inference metrics)
MOTION = INFERS                                       # the motion-filter planners (their carry is the filter's)
MANIPULABLE = ("planner_informed", "planner_knows_intention")   # policies that take an intention flip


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
      manipulate: ``"none"``, or an intention flip (:data:`INTENTION_FLIPS`: ``yield2not``,
        ``not2yield``) told to ``planner_informed`` / ``planner_knows_intention``
        (:func:`~jaxnav.policies.planners.flip_intentions`): the shift a policy that reads the
        states perfectly shows when told them wrong.
      prior_p_aggressive: ``planner_motion_prior``: the p(Aggressive) of its model of the world.
      decision_interval: the motion planners: simulator steps between two of its decisions (1:
        every 0.1 s; k > 1: its filter scores k-step predictions, for a driver that holds each
        action k steps, e.g. a distillation teacher beside a student deciding every k steps).
    """

    critical_gap_s: float = 2.5
    horizon_s: float = 6.0
    copies: int = 4
    quorum: float = 1.0
    manipulate: str = "none"
    prior_p_aggressive: float = 0.5
    decision_interval: int = 1

    def __post_init__(self):
        if not self.critical_gap_s > 0 or not self.horizon_s > 0:
            raise ValueError(f"critical_gap_s and horizon_s must be > 0, got {self}")
        if int(self.copies) < 1:
            raise ValueError(f"copies must be >= 1, got {self.copies!r}")
        if int(self.decision_interval) < 1:
            raise ValueError(f"decision_interval must be >= 1, got {self.decision_interval!r}")
        if not 0.0 < self.quorum <= 1.0:
            raise ValueError(f"quorum must lie in (0, 1], got {self.quorum!r}")
        if not 0.0 <= self.prior_p_aggressive <= 1.0:
            raise ValueError(f"prior_p_aggressive must be a probability in [0, 1], got {self.prior_p_aggressive!r}")
        if self.manipulate not in ("none",) + INTENTION_FLIPS:
            raise ValueError(f"manipulate must be 'none' or one of {list(INTENTION_FLIPS)}, got {self.manipulate!r}")


def model_params(name: str, params, options: PolicyOptions = PolicyOptions()):
    """The world a policy's model assumes: ``params`` itself, except ``planner_motion_prior``'s,
    which keeps p(Aggressive) ``options.prior_p_aggressive``."""
    if name == "planner_motion_prior":
        return params.replace(p_aggressive=jnp.asarray(options.prior_p_aggressive, jnp.float32))
    return params


def no_extras(n):
    """The inference fields of an evaluation record for a policy that infers nothing: ``trait_correct``
    and ``intention_correct`` all False, ``[n]``."""
    return {"trait_correct": jnp.zeros((n,), bool), "intention_correct": jnp.zeros((n,), bool)}


# ================================================================================================
# FIXED AND OBSERVATION-ONLY POLICIES
# ================================================================================================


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
    if options.manipulate != "none" and name not in MANIPULABLE:
        raise ValueError(f"manipulate={options.manipulate!r} needs a planner told the intentions "
                         f"({', '.join(MANIPULABLE)}), not {name!r}")
    if name in PLANNERS:
        return planner_policy(env, params, options.horizon_s, options.copies, PLANNERS[name], options.quorum,
                              options.manipulate), True
    if name in MOTION:
        return motion_planner_policy(env, model_params(name, params, options), options.horizon_s, options.copies,
                                     options.quorum, options.decision_interval), True
    raise ValueError(f"unknown policy {name!r}; choose one of {list(POLICIES)}")
