"""Spatio-temporal graph encoder (paper §VI-B, Fig. 2): LSTM -> message passing -> LSTM.

Observation layout (the only thing the networks know of the simulator, read from
:mod:`jaxnav.sim.observation`): ``obs`` float32 ``[A, OBS_DIM]`` (``OBS_DIM = 7``), ``A = 1 + N +
M`` fixed slots (row 0 ego, then vehicles, then pedestrians), columns ``OBS_FEATURES`` ``[x, y,
vx, vy, is_vehicle, is_pedestrian, present]`` in metres and m/s. The encoder takes
each row's type from its columns: row 0 is the ego; any other row is a pedestrian if
``is_pedestrian = 1`` and a vehicle otherwise. It never relies on N and M.

Per step, for every present slot:

1. bottom level: ``v_i = {Ego,Vehicle,Pedestrian}-LSTM^1(o_i)`` on the normalised kinematics
   ``[x/POS_SCALE, y/POS_SCALE, vx/VEL_SCALE, vy/VEL_SCALE]``; one parameter set per type,
   shared by all slots of the type;
2. message passing over the complete directed graph of present agents
   (``kind``: ``st_gat`` | ``st_gcn`` | ``st_sage``; see :mod:`jaxnav.nets.graph`), or for
   ``kind="lstm"`` none at all (the top level reads ``v_i`` directly: the paper's
   "Base+ISI(a)-LSTM");
3. top level: ``v~_i = {Ego,Vehicle,Pedestrian}-LSTM^2(v-bar_i)`` with the same sharing;
4. ``emb_i = [v_i || v~_i]`` (``[A, 2*hidden]``).

With ``motion_inputs=True`` the bottom LSTMs also read each slot's change of velocity since
the previous observation, ``[dvx, dvy] / DV_SCALE`` (zero at a slot's first observation): the
acceleration a driver's parameters act through (the IIDM's free-road and gap terms), which the
plain input shows only as a difference of two noisy inputs (10^-3 to 10^-2, beside
positions of order 1). The carry then holds the previous velocities (``carry["prev"]``, ``[A, 3]``:
``vx, vy, valid``).

Recurrent state is per slot. Where ``reset[i]`` is set, slot ``i``'s carries (both levels)
are restarted to zeros **before** the step's observation is read. An absent slot's carry is
held at zero, so an agent that enters an empty slot starts fresh even without ``reset``.
Absent slots send and receive nothing and their ``emb`` rows are exactly 0.

``with_ego=False`` is the counterfactual encoder (pre-trained "Encoder II"): row 0 is
treated as absent -- it is dropped from the graph before anything reads it, so every output
is independent of row 0 and ``emb[0] = 0``; it has no ego LSTMs.
"""

from __future__ import annotations

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxnav.sim.observation import IS_PEDESTRIAN, KINEMATICS, OBS_DIM, PRESENT, VELOCITY

from . import graph as graph_lib
from .lstm import lstm_cells_sequence
from .tiles import DEFAULT_TILE, time_tiled

ENCODER_KINDS = ("st_gat", "st_gcn", "st_sage", "lstm")

POS_SCALE = 30.0  # m: positions (about +-60 m) are divided by this inside the nets
VEL_SCALE = 10.0  # m/s: velocities (up to ~10 m/s) are divided by this inside the nets
DV_SCALE = 0.1    # m/s: a change of velocity between observations (motion_inputs) is divided by this

EGO, VEHICLE, PEDESTRIAN = 0, 1, 2
TYPE_NAMES = ("ego", "vehicle", "pedestrian")


def check_obs(obs: jax.Array) -> None:
    """chex assertions for one (unbatched) observation ``[A, OBS_DIM]``."""
    chex.assert_rank(obs, 2)
    chex.assert_shape(obs, (None, OBS_DIM))


def agent_types(obs: jax.Array) -> jax.Array:
    """int32 ``[A]``: 0 ego (row 0), 1 vehicle, 2 pedestrian (from ``is_pedestrian``)."""
    is_ped = obs[:, IS_PEDESTRIAN] > 0.5
    types = jnp.where(is_ped, PEDESTRIAN, VEHICLE)
    return types.at[0].set(EGO).astype(jnp.int32)


def present_mask(obs: jax.Array) -> jax.Array:
    """bool ``[A]``: ``present`` column > 0.5."""
    return obs[:, PRESENT] > 0.5


def normalised_kinematics(obs: jax.Array) -> jax.Array:
    """float ``[..., A, 4]``: ``[x, y]/POS_SCALE`` and ``[vx, vy]/VEL_SCALE`` (dimensionless)."""
    scale = jnp.array([POS_SCALE, POS_SCALE, VEL_SCALE, VEL_SCALE], obs.dtype)
    return obs[..., KINEMATICS] / scale


def velocity_change(obs: jax.Array, prev: jax.Array, present: jax.Array):
    """Change of velocity since the previous observation (``motion_inputs``).

    ``obs`` ``[A, OBS_DIM]``, ``prev`` ``[A, 3]`` (previous ``vx, vy`` in m/s and a 0/1 ``valid`` flag),
    ``present`` bool ``[A]``. Returns ``(dv, new_prev)``: ``dv`` float ``[A, 2]`` =
    ``(v - v_prev) / DV_SCALE`` where the slot was seen before, else 0; ``new_prev`` ``[A, 3]``
    (this step's velocities, valid where present)."""
    vel = obs[:, VELOCITY]
    valid = (prev[:, 2:3] > 0.5) & present[:, None]
    dv = jnp.where(valid, (vel - prev[:, :2]) / DV_SCALE, 0.0)
    new_prev = jnp.where(present[:, None], jnp.concatenate([vel, jnp.ones_like(vel[:, :1])], -1), 0.0)
    return dv, new_prev


def lstm_zeros(num: int, hidden: int) -> tuple[jax.Array, jax.Array]:
    """Zero LSTM carry ``(c, h)``, each float32 ``[num, hidden]``."""
    z = jnp.zeros((num, hidden), jnp.float32)
    return (z, z)


class TypedLSTM(nn.Module):
    """One LSTM step with a separate parameter set per agent type.

    Generic path (``segments=None``): every type's gate pre-activations are computed for all
    rows in one fused matmul (``[x || h] @ [W_ego | W_vehicle | W_pedestrian]``) and each row
    picks its own type's with ``jnp.where`` -- the type is read from the observation columns.
    Fast path (``segments`` given, e.g. ``(("ego", 0, 1), ("vehicle", 1, 9), ("pedestrian", 9,
    13))``): each contiguous block of rows is multiplied by its own type's weights only, a third
    of the work; the caller guarantees the rows' types match (the simulator's fixed slot layout).
    Both paths use the same parameters and give the same result where the layout holds.
    Params: one subtree per type in ``types`` with ``kernel_in`` ``[F, 4*features]``,
    ``kernel_rec`` ``[features, 4*features]`` (orthogonal init) and ``bias`` ``[4*features]``
    (gates i, f, g, o).
    """

    features: int
    types: tuple[str, ...] = TYPE_NAMES
    segments: tuple[tuple[str, int, int], ...] | None = None

    @nn.compact
    def __call__(self, carry, x: jax.Array, type_id: jax.Array):
        c, h = carry
        params = {}
        for name in self.types:
            k_in, k_rec, b = _GateParams(4 * self.features, name=name)(x.shape[-1])
            params[name] = (jnp.concatenate([k_in, k_rec], axis=0), b)
        xh = jnp.concatenate([x, h], axis=-1)
        g4 = 4 * self.features
        if self.segments is not None:
            pre = jnp.concatenate([xh[a:b] @ params[name][0] + params[name][1]
                                   for name, a, b in self.segments if b > a], axis=0)
        else:
            pre_all = xh @ jnp.concatenate([params[n][0] for n in self.types], axis=-1)
            pre_all = pre_all + jnp.concatenate([params[n][1] for n in self.types])
            pre = pre_all[:, :g4]
            for k, name in enumerate(self.types[1:], start=1):
                tid = TYPE_NAMES.index(name)
                pre = jnp.where((type_id == tid)[:, None], pre_all[:, k * g4 : (k + 1) * g4], pre)
        i, f, g, o = jnp.split(pre, 4, axis=-1)
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        return (c, h), h


def layout_segments(num_agents: int, slot_layout, with_ego: bool):
    """Row blocks ``(type, start, stop)`` of the fixed slot layout ``(N, M)`` (or None)."""
    if slot_layout is None:
        return None
    n, m = slot_layout
    if 1 + n + m != num_agents:
        raise ValueError(f"slot_layout {slot_layout} implies {1 + n + m} rows, obs has {num_agents}")
    first = "ego" if with_ego else "vehicle"     # without the ego, row 0 is absent (masked)
    return ((first, 0, 1), ("vehicle", 1, 1 + n), ("pedestrian", 1 + n, 1 + n + m))


class _GateParams(nn.Module):
    features: int  # 4 * hidden

    @nn.compact
    def __call__(self, in_features: int):
        hidden = self.features // 4
        k_in = self.param("kernel_in", nn.initializers.lecun_normal(), (in_features, self.features))
        k_rec = self.param("kernel_rec", nn.initializers.orthogonal(), (hidden, self.features))
        b = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return k_in, k_rec, b


class Encoder(nn.Module):
    """Spatio-temporal graph encoder for one scene (vmap for a batch).

    Attributes:
      kind: one of :data:`ENCODER_KINDS`.
      hidden: LSTM / graph width (64 in the paper).
      with_ego: ``False`` gives the counterfactual encoder that never sees row 0.
      graph_impl: ``"dense"`` (default, faster on CPU) or ``"segment"`` (jraph reference);
        same parameters, same outputs.
      relative_edges: ``kind="st_gat"`` only: relational messages with dynamic attention
        (:class:`jaxnav.nets.graph.GATLayer` ``relative=True``; the edge ``j -> i`` carries
        ``k_j - k_i`` of the normalised kinematics). jaxnav's extension, not the paper's GAT.
      motion_inputs: the bottom LSTMs also read each slot's change of velocity since the
        previous observation (:func:`velocity_change`); the carry gains ``"prev"``.
      slot_layout: optional static ``(N, M)``: rows 1..N are vehicles and the next M
        pedestrians (the simulator's fixed layout). The LSTMs then multiply each block by its
        own type's weights only (a third of the work) instead of reading types from the columns;
        same parameters, same outputs where the layout holds.

    Call: ``carry, emb = enc.apply(variables, carry, obs, reset)`` with ``carry`` from
    :meth:`initial_carry`, ``obs`` float32 ``[A, 7]``, ``reset`` bool ``[A]``; ``emb`` float32
    ``[A, 2*hidden]``. With ``return_attention=True`` it returns ``(carry, emb, coeff)``,
    ``coeff`` float32 ``[A, A]`` the message-passing weights (receiver row, sender column;
    GAT attention rows of present nodes with a present neighbour sum to 1; all zeros for
    ``kind="lstm"``).
    """

    kind: str = "st_gat"
    hidden: int = 64
    with_ego: bool = True
    graph_impl: str = "dense"
    slot_layout: tuple[int, int] | None = None
    motion_inputs: bool = False
    relative_edges: bool = False

    def __post_init__(self):
        if self.kind not in ENCODER_KINDS:
            raise ValueError(f"kind must be one of {ENCODER_KINDS}, got {self.kind!r}")
        if self.relative_edges and self.kind != "st_gat":
            raise ValueError(f"relative_edges needs kind='st_gat', got {self.kind!r}")
        if self.graph_impl not in graph_lib.GRAPH_IMPLS:
            raise ValueError(
                f"graph_impl must be one of {graph_lib.GRAPH_IMPLS}, got {self.graph_impl!r}"
            )
        super().__post_init__()

    def initial_carry(self, num_agents: int):
        """Zero carry: ``{"bottom": (c, h), "top": (c, h)}``, each float32 ``[A, hidden]``
        (and ``"prev"`` ``[A, 3]`` with ``motion_inputs``)."""
        carry = {
            "bottom": lstm_zeros(num_agents, self.hidden),
            "top": lstm_zeros(num_agents, self.hidden),
        }
        if self.motion_inputs:
            carry["prev"] = jnp.zeros((num_agents, 3), jnp.float32)
        return carry

    @nn.compact
    def __call__(self, carry, obs: jax.Array, reset: jax.Array, return_attention: bool = False):
        check_obs(obs)
        num = obs.shape[0]
        chex.assert_shape(reset, (num,))
        chex.assert_shape(
            [carry["bottom"][0], carry["bottom"][1], carry["top"][0], carry["top"][1]],
            (num, self.hidden),
        )
        types = agent_types(obs)
        present = present_mask(obs)
        if not self.with_ego:
            present = present.at[0].set(False)
        type_names = TYPE_NAMES if self.with_ego else TYPE_NAMES[1:]

        def restart(c, keep):
            return jax.tree.map(lambda x: jnp.where(keep[:, None], x, 0.0), c)

        # Restart carries of reset slots before reading this step's observation.
        keep = ~jnp.asarray(reset, bool)
        bottom_carry, top_carry = restart(carry["bottom"], keep), restart(carry["top"], keep)

        x = jnp.where(present[:, None], normalised_kinematics(obs), 0.0)
        if self.motion_inputs:
            dv, prev = velocity_change(obs, restart(carry["prev"], keep), present)
            x = jnp.concatenate([x, dv], axis=-1)
        segments = layout_segments(num, self.slot_layout, self.with_ego)
        bottom_carry, v = TypedLSTM(self.hidden, type_names, segments, name="bottom_lstm")(
            bottom_carry, x, types
        )
        v = jnp.where(present[:, None], v, 0.0)

        if self.kind == "lstm":
            v_bar, coeff = v, jnp.zeros((num, num), v.dtype)
        else:
            layer = graph_lib.GRAPH_LAYERS[self.kind]
            if self.relative_edges:
                kin = jnp.where(present[:, None], normalised_kinematics(obs), 0.0)
                v_bar, coeff = layer(self.hidden, impl=self.graph_impl, relative=True, name="graph")(v, present, kin)
            else:
                v_bar, coeff = layer(self.hidden, impl=self.graph_impl, name="graph")(v, present)

        top_carry, v_tilde = TypedLSTM(self.hidden, type_names, segments, name="top_lstm")(
            top_carry, v_bar, types
        )
        emb = jnp.where(present[:, None], jnp.concatenate([v, v_tilde], axis=-1), 0.0)
        # Absent slots hold a zero carry so a new agent starts fresh.
        new_carry = {"bottom": restart(bottom_carry, present), "top": restart(top_carry, present)}
        if self.motion_inputs:
            new_carry["prev"] = prev
        if return_attention:
            return new_carry, emb, coeff
        return new_carry, emb


def encode_sequence(encoder: Encoder, params, carry, obs: jax.Array, reset: jax.Array,
                    tile: int = DEFAULT_TILE):
    """``encoder`` over time-major sequences of ``B`` scenes: the numbers of ``T`` calls
    ``carry, emb = vmap(encoder.apply)(variables, carry, obs[t], reset[t])`` up to float rounding,
    computed level by level: the bottom LSTMs over all steps (:func:`jaxnav.nets.lstm.
    lstm_cells_sequence`: only the recurrence scanned, a hand-written gradient), the message
    passing on all steps at once in cache-sized tiles (it has no memory;
    :func:`jaxnav.nets.tiles.time_tiled`), then the top LSTMs the same way.

    Args:
      encoder: the :class:`Encoder`; it needs ``slot_layout`` (the LSTMs' row blocks).
      params: its parameters (``variables["params"]``).
      carry: as from :meth:`Encoder.initial_carry`, with a leading ``[B]`` axis.
      obs: float32 ``[T, B, A, 7]``.
      reset: bool ``[T, B, A]``.
      tile: steps per tile of the message passing.

    Returns:
      ``(carry after the last step [B, ...], emb float32 [T, B, A, 2 * hidden])``. Without a
      ``slot_layout`` or with ``motion_inputs`` (the velocity change reads the previous step) the
      steps are the encoder's own calls in a scan.
    """
    chex.assert_rank(obs, 4)
    chex.assert_shape(reset, obs.shape[:3])
    num = obs.shape[2]
    segments = layout_segments(num, encoder.slot_layout, encoder.with_ego)
    if encoder.motion_inputs or segments is None:
        step = jax.vmap(lambda c, o, r: encoder.apply({"params": params}, c, o, r))
        return jax.lax.scan(lambda c, inp: step(c, *inp), carry, (obs, reset))
    present = obs[..., PRESENT] > 0.5
    if not encoder.with_ego:
        present = present.at[..., 0].set(False)
    # a carry restarts before step t where the slot is reset, and where it was absent at t - 1
    # (the encoder holds an absent slot's carry at zero); the given carry is already held so
    absent_before = jnp.concatenate([jnp.zeros_like(present[:1]), ~present[:-1]], axis=0)
    restart = jnp.asarray(reset, bool) | absent_before
    blocks = [s for s in segments if s[2] > s[1]]

    def level(name, c0, xs):
        p = params[name]
        cells = [(p[t]["kernel_in"], p[t]["kernel_rec"], p[t]["bias"],
                  (c0[0][:, a:b], c0[1][:, a:b]), xs[:, :, a:b]) for t, a, b in blocks]
        (carries, hs) = lstm_cells_sequence(cells, [restart[:, :, a:b] for _, a, b in blocks])
        last = present[-1][..., None]
        c_end = tuple(jnp.where(last, jnp.concatenate([c[k] for c in carries], axis=1), 0.0) for k in (0, 1))
        return c_end, jnp.where(present[..., None], jnp.concatenate(hs, axis=2), 0.0)

    x = jnp.where(present[..., None], normalised_kinematics(obs), 0.0)
    with jax.named_scope("bottom_lstm"):
        bottom_carry, v = level("bottom_lstm", carry["bottom"], x)      # [T, B, A, H]
    if encoder.kind == "lstm":
        v_bar = v
    else:
        relative = {"relative": True} if encoder.relative_edges else {}
        layer = graph_lib.GRAPH_LAYERS[encoder.kind](encoder.hidden, impl=encoder.graph_impl, **relative)

        def one_graph(v_g, present_g, obs_g):
            extra = (jnp.where(present_g[:, None], normalised_kinematics(obs_g), 0.0),) if relative else ()
            return layer.apply({"params": params["graph"]}, v_g, present_g, *extra)[0]

        with jax.named_scope("graph"):
            v_bar = time_tiled(jax.vmap(jax.vmap(one_graph)), (v, present, obs), tile)
    with jax.named_scope("top_lstm"):
        top_carry, v_tilde = level("top_lstm", carry["top"], v_bar)
    emb = jnp.where(present[..., None], jnp.concatenate([v, v_tilde], axis=-1), 0.0)
    return {"bottom": bottom_carry, "top": top_carry}, emb
