"""The intersection environment, gymnax style: pure ``reset``/``step`` with params as a pytree.

``obs`` is float32 ``[A, 7]``, ``A = 1 + N + M`` slots (0 ego, 1..N vehicles, N+1..N+M
pedestrians), features ``[x, y, vx, vy, is_vehicle, is_pedestrian, present]`` (m, m/s) with
Gaussian noise of std ``params.obs_noise_std`` on the first four; empty slots are all zero. The
layout (``OBS_FEATURES`` and the column indices) and its assembly are
:mod:`jaxnav.sim.observation`'s.

``info`` (unbatched shapes): ``trait`` int32 ``[N]`` (0 conservative, 1 aggressive),
``intention`` int32 ``[N]`` (0 yield, 1 not yield), ``true_agents`` float32 ``[A, 4]``,
``new_agent`` bool ``[A]``, ``collision``/``goal``/``timeout`` bool scalars, ``contact`` bool
``[A]`` (the slots the ego's footprint overlaps on this transition), and — added by the
gymnax base class — ``terminated``, ``truncated`` and ``final_observation``.

Speed on the CPU (``bench/sim_throughput.py``) rests on three rules, each worth 2-3x:

* XLA recomputes "cheap" elementwise producers inside every consumer, so random draws and the
  moved state pass through :func:`jaxnav.sim.barrier.materialize` (a float divide XLA treats as
  expensive) and are computed once; without it the observation re-derived the whole step per
  element.
* Draws are flat (``[K]``, see :func:`jaxnav.sim.barrier.draw`): a ``[13, 4]`` draw vectorises
  over 4 lanes only.
* The observation noise is drawn one step ahead into ``EnvState.obs_noise``, so it is an input of
  the step, not a producer fused into the observation's assembly.

The core functions (``drivers``, ``pedestrians``, ``ego``, ``rng``) broadcast over trailing batch
axes ``b``; the environment calls them with ``b = ()`` and batches with ``jax.vmap``, which on the
CPU is 3x faster than batch-minor arrays (measured while building this).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from jaxnav.sim import drivers, pedestrians, rng, spaces
from jaxnav.sim import ego as E
from jaxnav.sim import layout as L
from jaxnav.sim.barrier import draw, materialize
from jaxnav.sim.observation import OBS_FEATURES, Geometry, observe
from jaxnav.sim.params import EnvParams, validate_params
from jaxnav.sim.state import EgoState, EnvState

NUM_ACTIONS = len(E.ACTION_SPEEDS)
REWARD_GOAL = 2.0
REWARD_COLLISION = -2.0
REWARD_SPEED = 0.01   # times |v_ego| / 4.5 m/s per step


class Stream:
    """Ids of the random streams of the counter-based RNG (:mod:`jaxnav.sim.rng`).

    A step's key becomes one 32-bit seed; sub-seeds are ``rng.derive(seed, id)`` and draws are
    ``sampler(seed, shape, id)``, so each id below names one independent stream.
    """

    RESET_UNIFORM = 1      # draw: a fresh episode's vehicles, pedestrians and ego
    RESET_NORMAL = 2       # draw: a fresh episode's desired-speed noise
    STEP_UNIFORM = 5       # draw: a step's pedestrian and vehicle spawns
    STEP_NORMAL = 7        # draw: the desired-speed noise of vehicles spawned in a step
    OBS_NOISE = 9          # draw (and derive, at a reset): the observation noise
    TRANSITION = 11        # derive: the seed of a step's dynamics
    AUTO_RESET = 12        # derive: the seed of the episode that replaces a finished one
    NEXT_NOISE = 13        # derive: the seed of the next observation's noise


class IntersectionEnv:
    """Ego left turn at a two-way-stop four-way intersection (or a T-junction).

    Args:
      layout: ``"four_way"`` or ``"t_junction"``.
      n_vehicles: number of surrounding-vehicle slots N (static). 8 by default.
      n_pedestrians: number of pedestrian slots M (static). 4 by default.
    """

    def __init__(self, layout: str = "four_way", n_vehicles: int = 8, n_pedestrians: int = 4):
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
            # §VIII-D: conservative drivers always yield, aggressive ones never do, and no
            # pedestrians ("the baseline methods cannot handle the pedestrians ... we simplified
            # the scenario into a T-intersection").
            return EnvParams(p_yield_conservative=1.0, p_yield_aggressive=0.0, pedestrians=False)
        return EnvParams()

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    # -- spaces: gymnax's classes when gymnax imports (spaces.classes imports it on the first
    # call), else the stand-ins of jaxnav.sim.spaces ---------------------------------------------
    def action_space(self, params: EnvParams | None = None):
        """``Discrete(3)``: index into target speeds (0.0, 1.0, 4.5) m/s."""
        return spaces.classes().Discrete(NUM_ACTIONS)

    def observation_space(self, params: EnvParams | None = None):
        """``Box(-100, 100, (A, 7), float32)``: one row per slot, features ``OBS_FEATURES``."""
        return spaces.classes().Box(-100.0, 100.0, (self.num_agents, len(OBS_FEATURES)), jnp.float32)

    def state_space(self, params: EnvParams | None = None):
        """``Dict({"time": Discrete(...)})``: the step counter, the field gymnax's states share."""
        S = spaces.classes()
        return S.Dict({"time": S.Discrete(L.MAX_STEPS * 100)})

    # -- validated public entry points --------------------------------------------------------
    def reset(self, key: jax.Array, params: EnvParams | None = None):
        """``obs, state = env.reset(key, params)``; concrete params are range-checked first."""
        params = self.default_params if params is None else validate_params(params)
        return self._jit_reset(key, params)

    @partial(jax.jit, static_argnames=("self",))
    def _jit_reset(self, key, params):
        return self.reset_env(key, params)

    def reset_with_labels(self, key: jax.Array, params: EnvParams | None = None):
        """``obs, state, labels``: a fresh episode with the labels of its first observation.

        ``labels`` holds the keys that ``step``'s ``info`` carries for the returned observation:
        ``trait``, ``intention`` int32 ``[N]``, ``true_agents`` float32 ``[A, 4]`` (noise-free
        x, y, vx, vy) and ``new_agent`` bool ``[A]`` (every present slot). This is the reset
        that learners and evaluation use (see :mod:`jaxnav.sim.driver`)."""
        params = self.default_params if params is None else validate_params(params)
        obs, state, true = self._reset(key, params)
        labels = {"trait": state.vehicles.trait, "intention": state.vehicles.intention,
                  "true_agents": true, "new_agent": state.new_agent}
        return obs, state, labels

    def step(self, key: jax.Array, state: EnvState, action, params: EnvParams | None = None):
        """``obs, state, reward, terminated, truncated, info``; auto-resets when done.

        As in gymnax, a finished episode is replaced by a fresh one in the same call and
        ``info["final_observation"]`` holds the last observation of the finished episode and
        ``info["final_labels"]`` its labels (the keys below; equal to the returned ones when the
        episode goes on), so a learner can bootstrap a truncated episode from it. The
        labels ``trait``, ``intention``, ``true_agents`` and ``new_agent`` always describe the
        *returned* observation (the new episode's after a reset, where ``new_agent`` marks every
        present slot), so they can be used as supervision targets for it as they are;
        ``collision``/``goal``/``timeout`` describe the transition that was taken.
        """
        params = self.default_params if params is None else validate_params(params)
        return self._step(key, state, action, params)

    @partial(jax.jit, static_argnames=("self",))
    def _step(self, key, state, action, params):
        return self._core_step(rng.seed(key), state, action, params)

    def _core_step(self, seed, state, action, params):
        """Step with auto-reset, from the step's 32-bit seed (see ``rng``)."""
        state_st, geo_st, reward, terminated, info = self._transition(
            rng.derive(seed, Stream.TRANSITION), state, action, params)
        truncated = self.is_truncated(state_st, params)
        done = terminated | truncated
        state_re = self._initial_state(rng.derive(seed, Stream.AUTO_RESET), params)
        pick = lambda a, b: jax.lax.select(jnp.broadcast_to(done, a.shape), a, b)
        state = jax.tree.map(pick, state_re, state_st)
        # the returned observation's columns from the selected state: one geometry, not a select
        # between the fresh episode's and the moved world's
        geo = self._agent_geometry(state, params, self._lanes(len(seed.shape)))
        # The noise was drawn a step ahead (``EnvState.obs_noise``); it serves the returned
        # observation and the final observation of a finished episode alike: the new episode's
        # state is independent of it either way.
        noise = params.obs_noise_std * state_st.obs_noise
        obs, true = self._observe(noise, geo)
        final_obs, final_true = self._observe(noise, geo_st)
        state = self._with_next_noise(state, seed)
        info = {
            **info,
            "trait": state.vehicles.trait, "intention": state.vehicles.intention,
            "true_agents": true, "new_agent": state.new_agent,
            "terminated": terminated, "truncated": truncated, "final_observation": final_obs,
            "final_labels": {"trait": state_st.vehicles.trait, "intention": state_st.vehicles.intention,
                             "true_agents": final_true, "new_agent": state_st.new_agent},
        }
        return obs, state, reward, terminated, truncated, info

    def is_truncated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return state.time >= params.max_steps

    def is_terminated(self, state: EnvState, params: EnvParams) -> jax.Array:
        return jnp.asarray(False)

    # -- internals ---------------------------------------------------------------------------
    def _lanes(self, nb: int) -> dict[str, jax.Array]:
        """Lane constants with ``nb`` trailing singleton axes (to broadcast against the batch)."""
        return {k: jnp.asarray(v).reshape(v.shape + (1,) * nb) for k, v in self._lanes_np.items()}

    def _agent_geometry(self, state: EnvState, params: EnvParams, lanes) -> Geometry:
        """The :class:`Geometry` of ``state``: every slot's position, velocity, box and presence."""
        ego, veh, peds = state.ego, state.vehicles, state.pedestrians
        b = ego.s.shape
        ex, ey, ch, sh = E.pose(ego.s)
        vx, vy = drivers.positions(veh, lanes)
        px, py = pedestrians.positions(peds)
        wx, wy = pedestrians.walk_direction(peds)
        cat = lambda e, v, p: jnp.concatenate([e[None], v, p], axis=0)
        x, y = cat(ex, vx, px), cat(ey, vy, py)
        vel_x = cat(ego.v * ch, lanes["dir_x"] * veh.v, wx * peds.speed)
        vel_y = cat(ego.v * sh, lanes["dir_y"] * veh.v, wy * peds.speed)
        hx, hy = E.aabb_half_extents(ch, sh)
        vert = lanes["vertical"]
        nb_shape = (self.n_vehicles,) + b
        vhx = jnp.broadcast_to(jnp.where(vert, E.HALF_WID, E.HALF_LEN), nb_shape)
        vhy = jnp.broadcast_to(jnp.where(vert, E.HALF_LEN, E.HALF_WID), nb_shape)
        pr = jnp.full((self.n_pedestrians,) + b, L.PEDESTRIAN_RADIUS)
        present = cat(jnp.broadcast_to(jnp.asarray(params.ego, bool), b), veh.active, peds.active)
        return Geometry(x=x, y=y, vx=vel_x, vy=vel_y, hx=cat(hx, vhx, pr), hy=cat(hy, vhy, pr),
                        present=present, ego_x=ex, ego_y=ey, ego_cos=ch, ego_sin=sh)

    def _draw_noise(self, seed):
        """Standard normals ``[A * 4, *b]`` (flat: see :func:`jaxnav.sim.barrier.draw`) for an
        observation's noise, scaled at use by ``params.obs_noise_std``."""
        return draw(seed, rng.normal_from_seed, [(self.num_agents * 4,)], Stream.OBS_NOISE)[0]

    def _with_next_noise(self, state, seed):
        """``state`` carrying a fresh draw for the next observation's noise (``obs_noise``)."""
        return state.replace(obs_noise=self._draw_noise(rng.derive(seed, Stream.NEXT_NOISE)))

    def _observe(self, noise, geo: Geometry):
        """``(obs [A, 7, *b], true [A, 4, *b])`` of ``geo`` with empty slots zeroed; ``noise``
        ``[A * 4, *b]`` (already scaled); see :func:`jaxnav.sim.observation.observe`."""
        return observe(noise, geo, self.n_vehicles)

    def _info(self, state, collision, goal, timeout):
        """The transition's labels, less ``true_agents`` (added with the observation)."""
        return {
            "trait": state.vehicles.trait, "intention": state.vehicles.intention,
            "new_agent": state.new_agent, "collision": collision, "goal": goal, "timeout": timeout,
        }

    def reset_env(self, key: jax.Array, params: EnvParams):
        obs, state, _ = self._reset(key, params)
        return obs, state

    def _reset(self, key: jax.Array, params: EnvParams):
        """``(obs, state, true_agents)``: a fresh episode and its noise-free ``[A, 4]`` states."""
        s = rng.seed(key)
        state = self._initial_state(s, params)
        geo = self._agent_geometry(state, params, self._lanes(len(s.shape)))
        obs, true = self._observe(params.obs_noise_std * state.obs_noise, geo)
        return obs, self._with_next_noise(state, s), true

    def _initial_state(self, seed, params: EnvParams):
        """A fresh episode's state (its ``obs_noise`` serves the episode's first observation)."""
        b = seed.shape
        lanes = self._lanes(len(b))
        n, m = self.n_vehicles, self.n_pedestrians
        u_veh, u_ped, u_ego = draw(seed, rng.uniform_from_seed, [(6, n), (6, m), (2,)], Stream.RESET_UNIFORM)
        (z_veh,) = draw(seed, rng.normal_from_seed, [(n,)], Stream.RESET_NORMAL)
        veh = drivers.initial_vehicles(lanes, u_veh, z_veh, params)
        peds = pedestrians.initial_pedestrians(u_ped, self.layout, params)
        s, v = E.initial_ego(u_ego)
        ego = EgoState(s=s, v=v, prev_error=jnp.zeros(b))
        veh, peds, ego = materialize((veh, peds, ego))
        ego_on = jnp.broadcast_to(jnp.asarray(params.ego, bool), b)
        present0 = jnp.concatenate([ego_on[None], veh.active, peds.active])
        return EnvState(time=jnp.zeros(b, jnp.int32), ego=ego, vehicles=veh, pedestrians=peds,
                        new_agent=present0, obs_noise=self._draw_noise(rng.derive(seed, Stream.OBS_NOISE)))

    def simulate(self, key: jax.Array, state: EnvState, action, params: EnvParams):
        """One transition of the true state, without observation or auto-reset: ``(state,
        reward, terminated, info)`` with ``info``'s ``collision``, ``goal``, ``timeout``,
        ``contact`` and labels. For lookahead planners that roll copies of the world forward
        (:mod:`jaxnav.policies`); the observation noise is not redrawn."""
        s = rng.seed(key)
        state, _, reward, terminated, info = self._transition(rng.derive(s, Stream.TRANSITION), state, action, params)
        return state, reward, terminated, info

    def step_env(self, key: jax.Array, state: EnvState, action, params: EnvParams):
        """One transition without auto-reset: ``obs, state, reward, terminated, info``."""
        s = rng.seed(key)
        state, geo, reward, terminated, info = self._transition(rng.derive(s, Stream.TRANSITION), state, action, params)
        obs, info["true_agents"] = self._observe(params.obs_noise_std * state.obs_noise, geo)
        return obs, self._with_next_noise(state, s), reward, terminated, info

    def _transition(self, seed, state: EnvState, action, params: EnvParams):
        """The dynamics: ``(state, geometry of the moved world, reward, terminated, info)``; the
        caller fills ``info["true_agents"]`` from the geometry."""
        b = seed.shape
        lanes = self._lanes(len(b))
        n, m = self.n_vehicles, self.n_pedestrians
        dt = L.DT
        ego, veh, peds = state.ego, state.vehicles, state.pedestrians
        ego_on = jnp.broadcast_to(jnp.asarray(params.ego, bool), b)

        geo = self._agent_geometry(state, params, lanes)
        flags = E.ego_interaction_flags(ego.s, ego.v, geo.ego_x, ego_on)

        # --- surrounding vehicles (IIDM) ---------------------------------------------------------
        ped_conf = pedestrians.lane_conflicts(peds, lanes)
        acc = drivers.vehicle_accelerations(veh, lanes, flags, ped_conf)
        go = drivers.vertical_decisions(veh, lanes, flags, ped_conf)

        # --- pedestrians --------------------------------------------------------------------------
        k = 1 + n                       # first pedestrian slot
        ped_pos, _, _ = geo.rows(k)
        (ox, oy), (ohx, ohy), opresent = geo.rows(0, k)
        # a pedestrian does not walk into a moving ego: its box counts 1 m larger for them
        grow = jnp.where(jnp.arange(k).reshape((k,) + (1,) * len(b)) == 0,
                         jnp.where(ego.v > L.EGO_MOVING, 1.0, 0.0), 0.0)
        p_blocked = pedestrians.blocked(peds, ped_pos, (ox, oy), (ohx + grow, ohy + grow), opresent,
                                        veh.s, veh.v, veh.active, lanes)

        # --- ego: PD on the target speed, safety brake ---------------------------------------------
        new_ego = self._move_ego(ego, action, geo, lanes, p_blocked, ego_on)

        # --- integrate the world ------------------------------------------------------------------
        veh = drivers.integrate(veh.replace(committed=veh.committed | go), acc, dt)
        front = veh.s + drivers.HALF_LEN
        at_line = lanes["vertical"] & ~veh.committed & (veh.v < 0.5) & (front > L.VERTICAL_STOP_S - 2.0)
        veh = veh.replace(stopped=veh.stopped | (veh.active & at_line))
        u_ped, u_veh = draw(seed, rng.uniform_from_seed, [(5, m), (4, n)], Stream.STEP_UNIFORM)
        (z_veh,) = draw(seed, rng.normal_from_seed, [(n,)], Stream.STEP_NORMAL)
        peds, ped_new = pedestrians.step_pedestrians(peds, p_blocked, u_ped, self.layout, params, dt)
        veh, veh_new = drivers.spawn_and_despawn(veh, lanes, u_veh, z_veh, params, dt)
        veh, peds, new_ego, veh_new, ped_new = materialize((veh, peds, new_ego, veh_new, ped_new))
        new_agent = jnp.concatenate([jnp.zeros((1,) + b, bool), veh_new, ped_new])
        state = EnvState(time=state.time + 1, ego=new_ego, vehicles=veh, pedestrians=peds, new_agent=new_agent,
                         obs_noise=state.obs_noise)
        moved = self._agent_geometry(state, params, lanes)
        reward, terminated, info = self._outcome(state, moved, veh_new, ped_new, ego_on, params)
        return state, moved, reward, terminated, info

    def _move_ego(self, ego: EgoState, action, geo: Geometry, lanes, p_blocked, ego_on) -> EgoState:
        """The ego's next state: PD control on ``action``'s target speed, overridden by the safety
        brake, in the world before the step (``geo``; ``p_blocked`` marks the pedestrians that
        stand blocked)."""
        b, n, m, dt = ego_on.shape, self.n_vehicles, self.n_pedestrians, L.DT
        ex, ey, ch, sh = geo.ego_x, geo.ego_y, geo.ego_cos, geo.ego_sin
        a_pd, err = E.pd_acceleration(action, ego.v, ego.prev_error, dt)
        # a walking pedestrian may step into the ego's path: a wider corridor; one that stands
        # waiting for the ego does not stop it (else both would wait for each other)
        margin = jnp.concatenate([jnp.full((n,) + b, 0.2), jnp.where(p_blocked, 0.2, E.PED_CORRIDOR)])
        # once its front is in the lanes the ego does not brake for crossing vehicles (it would
        # park inside a live lane); it still brakes for pedestrians and for vehicles ahead of it
        # that drive its way
        others_pos, others_ext, others_present = geo.rows(1)
        aligned = lanes["dir_x"] * ch + lanes["dir_y"] * sh > 0.5                  # [N, *b]
        in_lanes = ego.s > L.EGO_IN_LANES_S
        watch = jnp.concatenate([aligned | ~in_lanes, jnp.ones((m,) + b, bool)])
        brake = E.safety_brake(ex, ey, ch, sh, ego.v, others_pos, others_ext, others_present & watch, margin)
        a_ego = jnp.where(brake, -E.EMERGENCY_BRAKE, a_pd)
        v_ego = jnp.clip(ego.v + a_ego * dt, 0.0, E.V_MAX)
        s_ego = ego.s + 0.5 * (ego.v + v_ego) * dt
        return EgoState(s=jnp.where(ego_on, s_ego, ego.s), v=jnp.where(ego_on, v_ego, ego.v), prev_error=err)

    def _outcome(self, state: EnvState, moved: Geometry, veh_new, ped_new, ego_on, params: EnvParams):
        """``(reward, terminated, info)`` of a transition, judged on the moved world: ``state``
        after the step and its geometry ``moved``. Agents that entered this step (``veh_new``,
        ``ped_new``: far away at their lane or sidewalk starts) are excluded; vehicles that left
        were past their lane end."""
        b, k = ego_on.shape, 1 + self.n_vehicles
        veh, peds, new_ego, time = state.vehicles, state.pedestrians, state.ego, state.time
        nx, ny, nch, nsh = moved.ego_x, moved.ego_y, moved.ego_cos, moved.ego_sin
        veh_pos, (veh_hx, veh_hy), _ = moved.rows(1, k)
        ped_pos, _, _ = moved.rows(k)
        hit_v = E.box_overlaps(nx, ny, nch, nsh, veh_pos, veh_hx, veh_hy) & veh.active & ~veh_new
        hit_p = E.circle_overlaps(nx, ny, nch, nsh, ped_pos, L.PEDESTRIAN_RADIUS) & peds.active & ~ped_new
        collision = ego_on & (hit_v.any(axis=0) | hit_p.any(axis=0))
        goal = ego_on & (new_ego.s >= L.EGO_GOAL_S) & ~collision
        terminated = collision | goal
        timeout = (time >= params.max_steps) & ~terminated

        reward = jnp.where(ego_on, REWARD_GOAL * goal + REWARD_COLLISION * collision
                           + REWARD_SPEED * jnp.abs(new_ego.v) / 4.5, 0.0)
        info = self._info(state, collision, goal, timeout)
        info["contact"] = jnp.concatenate([jnp.zeros((1,) + b, bool), hit_v, hit_p]) & ego_on
        return reward.astype(jnp.float32), terminated, info

