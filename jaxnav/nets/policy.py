"""Recurrent actor-critic over the distance-ordered scene (paper §VIII-A).

The policy input is the concatenation of every agent's row, ordered by distance to the ego
(the ego row first, then present agents nearest first, empty slots last). Each row carries
``POLICY_ROW_FEATURES = 12`` features, attached to the agent *before* ordering::

    [x/30, y/30, vx/10, vy/10, is_vehicle, is_pedestrian, present,     # observation
     trait_0, trait_1, intention_0, intention_1,                       # internal state
     log1p(interactivity)]                                             # interactivity

The internal-state and interactivity columns are always there (zeros when not given), so
every framework variant has the same parameter shapes and inputs that are off contribute
nothing. They are zeroed on the ego row and on empty slots; internal states also on
pedestrian rows.

Actor and critic are separate: parameters under ``params["actor"]`` (LSTM + MLP -> logits)
and ``params["critic"]`` (LSTM + MLP -> value), each with its own LSTM carry, so training can
give them separate optimisers (``optax.multi_transform`` on the top-level key).

How the rows reach the LSTM (``Policy.arch``):

* ``"flat"`` (the paper's, §VIII-A): the ``A`` ordered rows flattened into one
  ``A * 12`` vector. Which weights read a vehicle depends on its rank by distance, so a rule
  such as "a yielding car near my conflict point lets me go" must be learnt once per rank.
* ``"ego_attention"`` (Leurent & Mercat 2019, "Social attention for autonomous decision-making
  in dense traffic"): every row, extended by its kinematics relative to the ego and an
  is-ego flag (``ATTENTION_ROW_FEATURES = 17``), goes through one shared MLP (hidden, tanh,
  hidden); the ego's embedding queries all present rows with ``ATTENTION_HEADS`` heads
  (empty slots masked out); the LSTM reads ``concat(ego embedding, attended)``
  (``2 * hidden``). The same weights read every agent, so what is learnt about one vehicle
  holds for all, and the input does not change with the slot count or order.

With ``Policy(conflict_inputs=True)`` (jaxnav's, beyond the paper) every row also carries the
three columns of :func:`jaxnav.nets.conflict.conflict_features` (each vehicle's distance and
time to the point where the ego's path enters its lane, and the ego's distance to that point)
after its other columns: ``POLICY_ROW_FEATURES + 3`` per row (flat), ``ATTENTION_ROW_FEATURES +
3`` (ego-attention).
"""

from __future__ import annotations

from typing import Optional

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.sim.observation import FLAGS, IS_PEDESTRIAN, IS_VEHICLE, KINEMATICS, NUM_KINEMATICS, OBS_DIM, PRESENT, X, Y

from .conflict import NUM_CONFLICT_FEATURES, conflict_features
from .encoder import check_obs, normalised_kinematics
from .lstm import lstm_sequence

INTERNAL_STATE_DIM = 4
POLICY_ROW_FEATURES = OBS_DIM + INTERNAL_STATE_DIM + 1      # a row's first OBS_DIM columns are the observation's
ATTENTION_ROW_FEATURES = POLICY_ROW_FEATURES + NUM_KINEMATICS + 1
ATTENTION_HEADS = 4
NUM_ACTIONS = 3
POLICY_ARCHS = ("flat", "ego_attention")


def distance_order(obs: jax.Array) -> jax.Array:
    """int32 ``[A]`` permutation: row 0 (ego) first, then present slots by Euclidean
    distance to the ego (nearest first; ties keep slot order), then empty slots in slot
    order (their distance counts as +inf; stable argsort)."""
    check_obs(obs)
    pos = obs[:, (X, Y)]
    dist = jnp.sqrt(jnp.sum(jnp.square(pos - pos[0]), axis=-1))
    dist = jnp.where(obs[:, PRESENT] > 0.5, dist, jnp.inf)
    dist = dist.at[0].set(-jnp.inf)
    return jnp.argsort(dist, stable=True).astype(jnp.int32)


def order_by_distance(obs: jax.Array, extra_features: Optional[jax.Array] = None) -> jax.Array:
    """Rows of ``concat(obs, extra_features)`` in :func:`distance_order`.

    Args:
      obs: float ``[A, 7]``.
      extra_features: optional float ``[A, F']`` per-slot features (aligned with ``obs``).

    Returns:
      float ``[A, 7 + F']`` (``[A, 7]`` without extras), raw (unnormalised) values.
    """
    check_obs(obs)
    rows = obs
    if extra_features is not None:
        chex.assert_rank(extra_features, 2)
        chex.assert_axis_dimension(extra_features, 0, obs.shape[0])
        rows = jnp.concatenate([obs, extra_features.astype(obs.dtype)], axis=-1)
    return rows[distance_order(obs)]


def policy_features(
    obs: jax.Array,
    internal_state: Optional[jax.Array] = None,
    interactivity: Optional[jax.Array] = None,
) -> jax.Array:
    """Per-slot policy rows ``[A, 12]`` (normalised, NOT yet ordered); see module doc.

    Args:
      obs: float ``[A, 7]``.
      internal_state: optional float ``[N, 4]`` (rows 1..N, the vehicle slots) or ``[A, 4]``
        (aligned with ``obs``): trait one-hot/probabilities (2) + intention (2).
      interactivity: optional float ``[A]`` scores (m^2), fed as ``log1p(w)``.
    """
    check_obs(obs)
    num = obs.shape[0]
    present = obs[:, PRESENT] > 0.5
    not_ego = jnp.arange(num) > 0
    vehicle = present & not_ego & (obs[:, IS_VEHICLE] > 0.5) & ~(obs[:, IS_PEDESTRIAN] > 0.5)
    if internal_state is None:
        isi = jnp.zeros((num, INTERNAL_STATE_DIM), obs.dtype)
    else:
        chex.assert_rank(internal_state, 2)
        chex.assert_axis_dimension(internal_state, 1, INTERNAL_STATE_DIM)
        isi = internal_state.astype(obs.dtype)
        if isi.shape[0] != num:  # [N, 4] -> rows 1..N
            n = isi.shape[0]
            if n > num - 1:
                raise ValueError(f"internal_state has {n} rows but obs only {num - 1} non-ego")
            isi = jnp.concatenate(
                [jnp.zeros((1, INTERNAL_STATE_DIM), obs.dtype), isi,
                 jnp.zeros((num - 1 - n, INTERNAL_STATE_DIM), obs.dtype)], axis=0)
        isi = jnp.where(vehicle[:, None], isi, 0.0)
    if interactivity is None:
        w = jnp.zeros((num, 1), obs.dtype)
    else:
        chex.assert_shape(interactivity, (num,))
        w = jnp.log1p(jnp.maximum(interactivity.astype(obs.dtype), 0.0))
        w = jnp.where(present & not_ego, w, 0.0)[:, None]
    base = jnp.concatenate([normalised_kinematics(obs), obs[:, FLAGS]], axis=-1)
    base = jnp.where(present[:, None], base, 0.0)
    return jnp.concatenate([base, isi, w], axis=-1)


def attention_rows(rows: jax.Array) -> jax.Array:
    """Ego-attention rows ``[A, 17]`` from policy rows ``[A, 12]`` (:func:`policy_features`,
    slot order, row 0 the ego): the rows, then ``[dx, dy, dvx, dvy]`` relative to the ego in the
    same scales (zero on empty slots), then an is-ego flag."""
    chex.assert_rank(rows, 2)
    chex.assert_axis_dimension(rows, 1, POLICY_ROW_FEATURES)
    present = rows[:, PRESENT] > 0.5
    rel = jnp.where(present[:, None], rows[:, KINEMATICS] - rows[0, KINEMATICS], 0.0)
    is_ego = (jnp.arange(rows.shape[0]) == 0).astype(rows.dtype)[:, None]
    return jnp.concatenate([rows, rel, is_ego], axis=-1)


class _Kernel(nn.Module):
    """A bias-free ``Dense``'s kernel ``[in_features, features]`` itself (same name, shape,
    initialiser and parameter path as ``nn.Dense(features, use_bias=False)``), for layers that
    regroup the product."""

    features: int

    @nn.compact
    def __call__(self, in_features: int):
        return self.param("kernel", nn.initializers.lecun_normal(), (in_features, self.features))


class EgoAttention(nn.Module):
    """Shared row MLP + multi-head attention with the ego's embedding as the only query.

    Call: ``out = EgoAttention(hidden)(rows)`` with ``rows`` float ``[..., A, row_features]``
    (:func:`attention_rows`, 17 columns, and the conflict columns after them with
    ``conflict_inputs``; row 0 the ego; any leading batch axes); returns float
    ``[..., 2 * hidden]``: ``concat(ego embedding, attention output)``. Rows with
    ``present == 0`` get no weight.

    With ``e_a`` the row embeddings, ``W_q, W_k, W_v`` the per-head projections::

        score_ha = (W_q e_0)_h . (W_k e_a)_h / sqrt(d) = (W_k,h (W_q e_0)_h) . e_a / sqrt(d)
        out_h    = sum_a att_ha (W_v e_a)_h             = W_v,h^T (sum_a att_ha e_a)

    The right-hand forms are computed: the keys and values of the ``A`` rows are never formed
    (two ``[hidden, hidden]`` products per row fewer); the parameters (``query``, ``key``,
    ``value`` kernels) and the result are those of the left-hand forms, up to float rounding.
    """

    hidden: int
    heads: int = ATTENTION_HEADS
    row_features: int = ATTENTION_ROW_FEATURES

    @nn.compact
    def __call__(self, rows):
        chex.assert_axis_dimension(rows, -1, self.row_features)
        ortho = nn.initializers.orthogonal(np.sqrt(2))
        e = jnp.tanh(nn.Dense(self.hidden, kernel_init=ortho, name="row_in")(rows))
        e = jnp.tanh(nn.Dense(self.hidden, kernel_init=ortho, name="row_out")(e))   # [..., A, H]
        d = max(self.hidden // self.heads, 1)
        ego = e[..., 0, :]
        q = nn.Dense(self.heads * d, use_bias=False, name="query")(ego)
        q = q.reshape(q.shape[:-1] + (self.heads, d))                     # [..., heads, d]
        w_k = _Kernel(self.heads * d, name="key")(self.hidden).reshape(self.hidden, self.heads, d)
        w_v = _Kernel(self.heads * d, name="value")(self.hidden).reshape(self.hidden, self.heads, d)
        q_k = jnp.einsum("ihd,...hd->...hi", w_k, q) / np.sqrt(d)        # [..., heads, H]
        present = rows[..., PRESENT] > 0.5
        present = present.at[..., 0].set(True)                           # the ego always is
        score = jnp.einsum("...hi,...ai->...ha", q_k, e)
        score = jnp.where(present[..., None, :], score, -1e9)
        att = jax.nn.softmax(score, axis=-1)                             # [..., heads, A]
        attended = jnp.einsum("...ha,...ai->...hi", att, e)              # [..., heads, H]
        out = jnp.einsum("...hi,ihd->...hd", attended, w_v)
        out = out.reshape(out.shape[:-2] + (self.heads * d,))
        out = nn.Dense(self.hidden, kernel_init=ortho, name="merge")(out)
        return jnp.concatenate([ego, out], axis=-1)


class _RecurrentTrunk(nn.Module):
    """[EgoAttention ->] LSTM(hidden) -> Dense(hidden) + tanh -> Dense(out_dim).

    Two halves, so a sequence can run the first for all its steps at once and scan only the
    second: :meth:`embed` (no recurrence) maps the flat ordered input (``arch="flat"``, returned
    as it is) or ``(rows [A, 17], context or None)`` (``arch="ego_attention"``) to the LSTM input;
    :meth:`step` is the recurrent part."""

    hidden: int
    out_dim: int
    out_scale: float
    arch: str = "flat"
    row_features: int = ATTENTION_ROW_FEATURES

    def setup(self):
        if self.arch == "ego_attention":
            self.attention = EgoAttention(self.hidden, row_features=self.row_features)
        self.lstm = nn.OptimizedLSTMCell(self.hidden)
        self.dense = nn.Dense(self.hidden, kernel_init=nn.initializers.orthogonal(np.sqrt(2)))
        self.out = nn.Dense(self.out_dim, kernel_init=nn.initializers.orthogonal(self.out_scale))

    def embed(self, x):
        if self.arch == "ego_attention":
            rows, context = x
            x = self.attention(rows)
            if context is not None:
                x = jnp.concatenate([x, context.astype(x.dtype)])
        return x

    def step(self, carry, x):
        carry, h = self.lstm(carry, x)
        return carry, self.head(h)

    def head(self, h):
        """``Dense(hidden) + tanh -> Dense(out_dim)`` on LSTM outputs ``[..., hidden]``."""
        return self.out(jnp.tanh(self.dense(h)))

    def __call__(self, carry, x):
        return self.step(carry, self.embed(x))


class Policy(nn.Module):
    """Recurrent actor-critic for one environment (vmap for a batch).

    Call: ``carry, logits, value = policy.apply(variables, carry, obs, reset,
    internal_state=None, interactivity=None)`` with ``carry`` from :meth:`initial_carry`,
    ``obs`` float32 ``[A, 7]``, ``reset`` bool scalar (restarts both LSTM carries *before*
    reading ``obs``), ``internal_state`` ``[N, 4]`` or ``[A, 4]``, ``interactivity`` ``[A]``,
    ``context`` optional float ``[D]`` appended to the flattened input (shared-encoder variants),
    ``critic_internal_state`` optional ``[N, 4]`` the critic reads in place of ``internal_state``
    (an asymmetric actor-critic: the value function told the true states in training);
    returns ``logits`` float32 ``[num_actions]`` (wrap with :func:`action_distribution`)
    and ``value`` float32 scalar. Params: ``{"actor": ..., "critic": ...}``, each
    [``attention`` (``arch="ego_attention"``)] -> ``lstm`` (hidden) -> ``dense`` (hidden, tanh)
    -> ``out`` (logits: orthogonal init scale 0.01; value: 1.0). With ``arch="flat"`` the LSTM
    input is ``A * POLICY_ROW_FEATURES`` wide, with ``"ego_attention"`` ``2 * hidden`` (+ D).
    ``conflict_inputs``: each row gains the conflict columns (module doc).

    The call is :meth:`inputs` (everything without recurrence: features, ordering, attention)
    then :meth:`recurrent`; over a sequence, run ``inputs`` on all steps at once
    (``apply(..., method=Policy.inputs)`` under ``vmap``) and then :meth:`sequence`
    (``method=Policy.sequence``), which scans only the LSTMs' recurrences: the same numbers up
    to float rounding, far fewer operations inside the scan.
    """

    hidden: int = 64
    num_actions: int = NUM_ACTIONS
    arch: str = "flat"
    conflict_inputs: bool = False

    def setup(self):
        if self.arch not in POLICY_ARCHS:
            raise ValueError(f"Policy.arch must be one of {POLICY_ARCHS}, got {self.arch!r}")
        width = ATTENTION_ROW_FEATURES + (NUM_CONFLICT_FEATURES if self.conflict_inputs else 0)
        self.actor = _RecurrentTrunk(self.hidden, self.num_actions, 0.01, self.arch, width)
        self.critic = _RecurrentTrunk(self.hidden, 1, 1.0, self.arch, width)

    def initial_carry(self):
        """``{"actor": (c, h), "critic": (c, h)}``, each float32 ``[hidden]``."""
        z = jnp.zeros((self.hidden,), jnp.float32)
        return {"actor": (z, z), "critic": (z, z)}

    def inputs(self, obs, internal_state=None, interactivity=None, context=None, critic_internal_state=None):
        """The LSTM inputs ``{"actor": x, "critic": x}`` (float ``[F]`` each) of one step.
        ``critic_internal_state`` (``[N, 4]`` or ``[A, 4]``), when given, replaces
        ``internal_state`` in the critic's rows alone (a privileged critic)."""
        check_obs(obs)
        if context is not None:
            # shared-encoder variants (ISI b/d/e): e.g. the ego's graph embedding [D]
            chex.assert_rank(context, 1)
        x = self._trunk_input(obs, policy_features(obs, internal_state, interactivity), context)
        x_critic = x
        if critic_internal_state is not None:
            x_critic = self._trunk_input(obs, policy_features(obs, critic_internal_state, interactivity), context)
        return {"actor": self.actor.embed(x), "critic": self.critic.embed(x_critic)}

    def _trunk_input(self, obs, rows, context):
        extra = conflict_features(obs) if self.conflict_inputs else None
        if self.arch == "flat":
            if extra is not None:
                rows = jnp.concatenate([rows, extra], axis=-1)
            # features attached per slot first, then the rows are put in distance order
            x = rows[distance_order(obs)].reshape(-1)
            if context is not None:
                x = jnp.concatenate([x, context.astype(x.dtype)])
            return x
        rows = attention_rows(rows)
        if extra is not None:
            rows = jnp.concatenate([rows, extra], axis=-1)
        return rows, context

    def recurrent(self, carry, inputs, reset):
        """One recurrent step from :meth:`inputs`: ``(carry, logits [num_actions], value [])``;
        ``reset`` (bool scalar) restarts both carries first."""
        chex.assert_rank(reset, 0)
        carry = jax.tree.map(lambda c: jnp.where(reset, jnp.zeros_like(c), c), carry)
        actor_carry, logits = self.actor.step(carry["actor"], inputs["actor"])
        critic_carry, value = self.critic.step(carry["critic"], inputs["critic"])
        return {"actor": actor_carry, "critic": critic_carry}, logits, value[0]

    def sequence(self, carry, inputs, resets):
        """:meth:`recurrent` over a time-major sequence: ``inputs`` ``{"actor", "critic"}`` each
        ``[T, ..., F]`` (:meth:`inputs` of every step), ``resets`` bool ``[T, ...]``, ``carry`` as
        from :meth:`initial_carry` with the same leading axes ``[...]``. Returns
        ``(carry, logits [T, ..., num_actions], values [T, ...])``, the numbers of ``T``
        :meth:`recurrent` steps up to float rounding, with only the recurrences scanned."""
        trunks = (self.actor, self.critic)
        (actor_carry, critic_carry), (h_actor, h_critic) = lstm_sequence(
            tuple(t.lstm.variables["params"] for t in trunks), (carry["actor"], carry["critic"]),
            (inputs["actor"], inputs["critic"]), resets)      # both recurrences in one scan
        logits, value = self.actor.head(h_actor), self.critic.head(h_critic)
        return {"actor": actor_carry, "critic": critic_carry}, logits, value[..., 0]

    def __call__(self, carry, obs, reset, internal_state=None, interactivity=None, context=None,
                 critic_internal_state=None):
        chex.assert_rank(reset, 0)
        return self.recurrent(carry, self.inputs(obs, internal_state, interactivity, context, critic_internal_state),
                              reset)


ActorCritic = Policy


def action_distribution(logits: jax.Array):
    """``distrax.Categorical`` over the actions from policy logits ``[..., num_actions]``.

    (distrax is imported here, not at module import: it pulls in TFP, ~2.5 s.)
    """
    import distrax

    return distrax.Categorical(logits=logits)
