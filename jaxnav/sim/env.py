"""The intersection environment, gymnax style: pure ``reset``/``step`` with params as a pytree.

``obs`` is float32 ``[A, 7]``, ``A = 1 + N + M`` slots (0 ego, 1..N vehicles, N+1..N+M
pedestrians), features ``[x, y, vx, vy, is_vehicle, is_pedestrian, present]`` (m, m/s) with
Gaussian noise of std ``params.obs_noise_std`` on the first four; empty slots are all zero.

``info`` (unbatched shapes): ``trait`` int32 ``[N]`` (0 conservative, 1 aggressive),
``intention`` int32 ``[N]`` (0 yield, 1 not yield), ``true_agents`` float32 ``[A, 4]``,
``new_agent`` bool ``[A]``, ``collision``/``goal``/``timeout`` bool scalars, ``contact`` bool
``[A]`` (the slots the ego's footprint overlaps on this transition), and — added by the
gymnax base class — ``terminated``, ``truncated`` and ``final_observation``.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnax.environments import environment, spaces

from jaxnav.sim import drivers, pedestrians, rng
from jaxnav.sim import ego as E
from jaxnav.sim import layout as L
from jaxnav.sim.params import EnvParams, validate_params
from jaxnav.sim.state import EgoState, EnvState, PedestrianState, VehicleState

OBS_FEATURES = ("x", "y", "vx", "vy", "is_vehicle", "is_pedestrian", "present")
NUM_ACTIONS = len(E.ACTION_SPEEDS)
REWARD_GOAL = 2.0
REWARD_COLLISION = -2.0
REWARD_SPEED = 0.01   # times |v_ego| / 4.5 m/s per step


class IntersectionEnv(environment.Environment):
    """Ego left turn at a two-way-stop four-way intersection (or a T-junction).

    Args:
      layout: ``"four_way"`` or ``"t_junction"``.
      n_vehicles: number of surrounding-vehicle slots N (static). 8 by default.
      n_pedestrians: number of pedestrian slots M (static). 4 by default.
    """

    def __init__(self, layout: str = "four_way", n_vehicles: int = 8, n_pedestrians: int = 4):
        super().__init__()
        if layout not in L.LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}; choose one of {sorted(L.LAYOUTS)}")
        if int(n_vehicles) < 0 or int(n_pedestrians) < 0:
            raise ValueError("n_vehicles and n_pedestrians must be non-negative")
        self.layout = L.LAYOUTS[layout]
        self.n_vehicles = int(n_vehicles)
        self.n_pedestrians = int(n_pedestrians)
        self.num_agents = 1 + self.n_vehicles + self.n_pedestrians
        self._lanes_np = L.lane_arrays(self.layout, self.n_vehicles)

    # -- identity: equal configurations share compiled functions -----------------------------
    def _key(self):
        return (self.layout.name, self.n_vehicles, self.n_pedestrians)

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, IntersectionEnv) and self._key() == other._key()

    def __repr__(self):
        return f"IntersectionEnv(layout={self.layout.name!r}, n_vehicles={self.n_vehicles}, n_pedestrians={self.n_pedestrians})"

    @property
    def name(self) -> str:
        return f"jaxnav-{self.layout.name}"

    @property
    def default_params(self) -> EnvParams:
        if self.layout.name == "t_junction":
            # §VIII-D: conservative drivers always yield, aggressive ones never do.
            return EnvParams(p_yield_conservative=1.0, p_yield_aggressive=0.0)
        return EnvParams()

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        """Discrete(3): index into target speeds (0.0, 1.0, 4.5) m/s."""
        return spaces.Discrete(NUM_ACTIONS)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-100.0, 100.0, (self.num_agents, len(OBS_FEATURES)), jnp.float32)

    def state_space(self, params: EnvParams | None = None) -> spaces.Dict:
        return spaces.Dict({"time": spaces.Discrete(L.MAX_STEPS * 100)})

    # -- validated public entry points --------------------------------------------------------
    def reset(self, key: jax.Array, params: EnvParams | None = None):
        """``obs, state = env.reset(key, params)``; concrete params are range-checked first."""
        params = self.default_params if params is None else validate_params(params)
        return super().reset(key, params)

    def step(self, key: jax.Array, state: EnvState, action, params: EnvParams | None = None):
        """``obs, state, reward, terminated, truncated, info``; auto-resets when done.

        As in gymnax, a finished episode is replaced by a fresh one in the same call and
        ``info["final_observation"]`` holds the last observation of the finished episode. The
        labels ``trait``, ``intention``, ``true_agents`` and ``new_agent`` always describe the
        *returned* observation (the new episode's after a reset, where ``new_agent`` marks every
        present slot), so they can be used as supervision targets for it as they are;
        ``collision``/``goal``/``timeout`` describe the transition that was taken.
        """
        params = self.default_params if params is None else validate_params(params)
        return self._step(key, state, action, params)

    @partial(jax.jit, static_argnames=("self",))
    def _step(self, key, state, action, params):
        # Two independent draws from one key without a threefry split (see ``rng``).
        key_step = rng.bits(key, (2,), stream=11)
        key_reset = rng.bits(key, (2,), stream=12)
        obs_st, state_st, reward, terminated, info = self.step_env(key_step, state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = terminated | truncated
        obs_re, state_re, true_re = self._reset(key_reset, params)
        pick = lambda a, b: jax.lax.select(jnp.broadcast_to(done, a.shape), a, b)
        state = jax.tree.map(pick, state_re, state_st)
        obs = pick(obs_re, obs_st)
        info = {
            **info,
            "trait": state.vehicles.trait, "intention": state.vehicles.intention,
            "true_agents": pick(true_re, info["true_agents"]), "new_agent": state.new_agent,
            "terminated": terminated, "truncated": truncated, "final_observation": obs_st,
        }
        return obs, state, reward, terminated, truncated, info

    def is_truncated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return state.time >= params.max_steps

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.asarray(False)

    # -- internals ---------------------------------------------------------------------------
    def _lanes(self) -> dict[str, jax.Array]:
        return {k: jnp.asarray(v) for k, v in self._lanes_np.items()}

    def _agent_geometry(self, state: EnvState, params: EnvParams, lanes):
        """Noise-free positions/velocities ``[A, 4]``, half extents ``[A, 2]``, presence ``[A]``,
        plus the ego pose tuple."""
        ego, veh, peds = state.ego, state.vehicles, state.pedestrians
        ex, ey, ch, sh = E.pose(ego.s)
        ego_row = jnp.stack([ex, ey, ego.v * ch, ego.v * sh])[None]
        vpos = drivers.positions(veh, lanes)
        vvel = lanes["direction"] * veh.v[:, None]
        ppos = pedestrians.positions(peds)
        pvel = pedestrians.walk_direction(peds) * peds.speed[:, None]
        true = jnp.concatenate([ego_row, jnp.concatenate([vpos, vvel], 1), jnp.concatenate([ppos, pvel], 1)], 0)
        hx, hy = E.aabb_half_extents(ch, sh)
        vext = jnp.where(lanes["vertical"][:, None], jnp.array([E.HALF_WID, E.HALF_LEN]),
                         jnp.array([E.HALF_LEN, E.HALF_WID]))
        pext = jnp.full((self.n_pedestrians, 2), L.PEDESTRIAN_RADIUS)
        ext = jnp.concatenate([jnp.stack([hx, hy])[None], vext, pext], 0)
        present = jnp.concatenate([jnp.asarray(params.ego, bool)[None], veh.active, peds.active])
        return true, ext, present, (ex, ey, ch, sh)

    def _observe(self, key, true, present, params):
        n = self.num_agents
        kind = np.zeros((n, 2), np.float32)
        kind[: 1 + self.n_vehicles, 0] = 1.0
        kind[1 + self.n_vehicles:, 1] = 1.0
        noise = params.obs_noise_std * rng.normal(key, (n, 4), stream=9)
        pres = present.astype(jnp.float32)[:, None]
        obs = jnp.concatenate([true + noise, jnp.asarray(kind), jnp.ones((n, 1))], axis=1) * pres
        true = true * pres
        return obs, true

    def _info(self, state, true, collision, goal, timeout):
        return {
            "trait": state.vehicles.trait, "intention": state.vehicles.intention,
            "true_agents": true, "new_agent": state.new_agent,
            "collision": collision, "goal": goal, "timeout": timeout,
        }

    def reset_env(self, key: jax.Array, params: EnvParams):
        obs, state, _ = self._reset(key, params)
        return obs, state

    def _reset(self, key: jax.Array, params: EnvParams):
        lanes = self._lanes()
        n, m = self.n_vehicles, self.n_pedestrians
        veh = drivers.initial_vehicles(lanes, rng.uniform(key, (6, n), 1), rng.normal(key, (n,), 2), params)
        peds = pedestrians.initial_pedestrians(rng.uniform(key, (7, m), 3), self.layout, params)
        s, v = E.initial_ego(rng.uniform(key, (2,), 4))
        k_obs = key
        ego = EgoState(s=s, v=v, prev_error=jnp.zeros(()))
        present0 = jnp.concatenate([jnp.asarray(params.ego, bool)[None], veh.active, peds.active])
        state = EnvState(time=jnp.zeros((), jnp.int32), ego=ego, vehicles=veh, pedestrians=peds,
                         new_agent=present0)
        true, _, present, _ = self._agent_geometry(state, params, lanes)
        obs, true = self._observe(k_obs, true, present, params)
        return obs, state, true

    def step_env(self, key: jax.Array, state: EnvState, action, params: EnvParams):
        lanes = self._lanes()
        n, m = self.n_vehicles, self.n_pedestrians
        dt = L.DT
        ego, veh, peds = state.ego, state.vehicles, state.pedestrians
        ego_on = jnp.asarray(params.ego, bool)

        true, ext, present, (ex, ey, ch, sh) = self._agent_geometry(state, params, lanes)
        flags = E.ego_interaction_flags(ego.s, ego.v, ex, ego_on)

        # --- surrounding vehicles (IIDM) ---------------------------------------------------------
        ped_conf = pedestrians.lane_conflicts(peds, lanes)
        acc = drivers.vehicle_accelerations(veh, lanes, flags, ped_conf)
        go = drivers.vertical_decisions(veh, lanes, flags, ped_conf)

        # --- pedestrians --------------------------------------------------------------------------
        ppos = true[1 + n:, :2]
        p_blocked = pedestrians.blocked(peds, ppos, true[: 1 + n, :2], ext[: 1 + n], present[: 1 + n],
                                        veh.s, veh.v, veh.active, lanes)

        # --- ego: PD on the target speed, safety brake ---------------------------------------------
        a_pd, err = E.pd_acceleration(action, ego.v, ego.prev_error, dt)
        # a walking pedestrian may step into the ego's path: a wider corridor; one that stands
        # waiting for the ego does not stop it (else both would wait for each other)
        margin = jnp.concatenate([jnp.full((n,), 0.2), jnp.where(p_blocked, 0.2, E.PED_CORRIDOR)])
        brake = E.safety_brake(ex, ey, ch, sh, ego.v, true[1:, :2], ext[1:], present[1:], margin)
        a_ego = jnp.where(brake, -E.EMERGENCY_BRAKE, a_pd)
        v_ego = jnp.clip(ego.v + a_ego * dt, 0.0, E.V_MAX)
        s_ego = ego.s + 0.5 * (ego.v + v_ego) * dt
        new_ego = EgoState(s=jnp.where(ego_on, s_ego, ego.s), v=jnp.where(ego_on, v_ego, ego.v),
                           prev_error=err)

        # --- integrate the world ------------------------------------------------------------------
        veh = drivers.integrate(veh.replace(committed=veh.committed | go), acc, dt)
        front = veh.s + drivers.HALF_LEN
        at_line = lanes["vertical"] & ~veh.committed & (veh.v < 0.5) & (front > L.VERTICAL_STOP_S - 2.0)
        veh = veh.replace(stopped=veh.stopped | (veh.active & at_line))
        peds, ped_new = pedestrians.step_pedestrians(peds, p_blocked, rng.uniform(key, (6, m), 5),
                                                     self.layout, params, dt)

        veh, veh_new = drivers.spawn_and_despawn(veh, lanes, rng.uniform(key, (5, n), 6),
                                                 rng.normal(key, (n,), 7), params, dt)
        new_agent = jnp.concatenate([jnp.zeros((1,), bool), veh_new, ped_new])
        time = state.time + 1
        state = EnvState(time=time, ego=new_ego, vehicles=veh, pedestrians=peds, new_agent=new_agent)
        true, _, present, (nx, ny, nch, nsh) = self._agent_geometry(state, params, lanes)

        # --- outcome on the moved world (agents that entered this step, far away at their lane or
        # sidewalk starts, are excluded; vehicles that left were past their lane end) -------------
        vhx = jnp.where(lanes["vertical"], E.HALF_WID, E.HALF_LEN)
        vhy = jnp.where(lanes["vertical"], E.HALF_LEN, E.HALF_WID)
        hit_v = E.box_overlaps(nx, ny, nch, nsh, true[1:1 + n, :2], vhx, vhy) & veh.active & ~veh_new
        hit_p = E.circle_overlaps(nx, ny, nch, nsh, true[1 + n:, :2], L.PEDESTRIAN_RADIUS) & peds.active & ~ped_new
        collision = ego_on & (hit_v.any() | hit_p.any())
        goal = ego_on & (new_ego.s >= L.EGO_GOAL_S) & ~collision
        terminated = collision | goal
        timeout = (time >= params.max_steps) & ~terminated

        obs, true = self._observe(key, true, present, params)
        reward = jnp.where(ego_on, REWARD_GOAL * goal + REWARD_COLLISION * collision
                           + REWARD_SPEED * jnp.abs(new_ego.v) / 4.5, 0.0)
        info = self._info(state, true, collision, goal, timeout)
        info["contact"] = jnp.concatenate([jnp.zeros((1,), bool), hit_v, hit_p]) & ego_on
        return obs, state, reward.astype(jnp.float32), terminated, info


def make(name: str = "four_way", **kwargs: Any) -> IntersectionEnv:
    """Build an environment: ``jaxnav.make("four_way")`` or ``jaxnav.make("t_junction")``.

    Keyword overrides are static: ``n_vehicles=`` and ``n_pedestrians=``.
    """
    unknown = set(kwargs) - {"n_vehicles", "n_pedestrians"}
    if unknown:
        raise TypeError(f"unknown make() option(s) {sorted(unknown)}; allowed: n_vehicles, n_pedestrians")
    return IntersectionEnv(layout=name, **kwargs)
