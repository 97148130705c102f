"""Message passing on the fully connected, directed, padded agent graph.

Every time step the scene is a fully connected directed graph over the agents that are
*present* (paper §VI-B): node ``i`` receives one edge from every other present node ``j``.
Slots are fixed (``A`` of them), so the edge list is static: all ``A*(A-1)`` ordered pairs
``(sender j, receiver i)``, ``j != i``. Absent slots take no part: they send nothing and
receive nothing, and their output rows are exactly 0.

Each layer has two implementations sharing one parameter tree (``impl`` attribute):

* ``"segment"`` -- the reference: a :class:`jraph.GraphsTuple` over the static edge list,
  with jraph's own ``GAT`` / ``GraphConvolution`` / ``segment_*`` ops. Masking follows jraph's
  padding convention: one dummy node (index ``A``, zero features) is appended and every edge
  touching an absent slot is redirected to ``dummy -> dummy``, so absent slots have no edges
  at all and the softmax / degrees / means are over present neighbours only.
* ``"dense"`` (default) -- the same maths on ``[A, A]`` masked matrices. On XLA CPU this is
  several times faster than the gather/scatter segment ops for ``A ~ 13`` (see
  ``bench/encoder_throughput.py``); ``tests/nets`` checks both give the same output.

Each layer maps node features ``[A, F]`` and ``present`` bool ``[A]`` to
``(out [A, features], coeff [A, A])`` where ``coeff[i, j]`` is the aggregation weight of sender
``j`` in receiver ``i``'s update (GAT: attention alpha_ij; GCN: the normalised adjacency;
SAGE: the mean weights ``1/|N(i)|``); rows of absent nodes and of isolated nodes are 0.

Choices (documented deviations/decisions):

* GAT has **no self loops** -- the paper's GAT sums over the direct neighbours ``N^i`` of
  node ``i`` (the node's own history reaches the final embedding through the concatenation
  of the bottom-level feature). A present node with no present neighbour gets
  ``sigma(0) = 0``. Single head, ``LeakyReLU(0.2)`` logits, ``sigma = ELU`` (as in GAT).
  ``add_self_edges=True`` gives the original Velickovic variant.
* ``relative=True`` (jaxnav's extension, not the paper's): the edge ``j -> i`` also carries the
  sender's kinematics relative to the receiver, ``r_ij = k_j - k_i`` (normalised positions and
  velocities, ``[A, A, 4]``), and the attention is *dynamic* (GATv2, Brody et al. 2022):
  ``alpha_ij = softmax_j a^T LeakyReLU(Q v_i + W v_j + U r_ij)``,
  ``out_i = ELU(sum_j alpha_ij (W v_j + U r_ij))``. The paper's additive logits
  ``a_dst^T W v_i + a_src^T W v_j`` rank every receiver's neighbours in (nearly) the same order
  (the receiver's term cancels in the softmax), and its messages carry only the sender, so a
  node cannot pick out, say, the vehicle just ahead of it nor read its gap to it.
* GCN (appendix): ``sigma(D^-1/2 (A+I) D^-1/2 V W)`` over present nodes, ``sigma = ReLU``.
* GraphSAGE (appendix): ``sigma(W [v_i || mean_{j in N(i)} v_j])``, then L2-normalised;
  mean of an empty neighbourhood is 0, ``sigma = ReLU``.
* None of the weight matrices has a bias (as in the equations), so zeros stay zeros.
"""

from __future__ import annotations

import functools

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import jraph
import numpy as np

GRAPH_IMPLS = ("dense", "segment")
_NEG = -1e9  # logit of a masked edge (exp underflows to exactly 0 next to any real logit)


# ----------------------------------------------------------------------------- graph helpers
@functools.lru_cache(maxsize=None)
def fully_connected_edges(num_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Static edge list of the complete directed graph without self loops.

    Returns ``(senders, receivers)``, int32 numpy arrays of length ``num_nodes*(num_nodes-1)``,
    receiver-major: edges ``(j -> i)`` for ``i`` in order, ``j != i`` in order.
    """
    r, s = np.meshgrid(np.arange(num_nodes), np.arange(num_nodes), indexing="ij")
    keep = r != s
    return s[keep].astype(np.int32), r[keep].astype(np.int32)


def build_graph(nodes: jax.Array, present: jax.Array) -> jraph.GraphsTuple:
    """Padded :class:`jraph.GraphsTuple` of the present agents.

    Args:
      nodes: float ``[A, F]`` node features (rows of absent slots should be 0).
      present: bool ``[A]``.

    Returns:
      A GraphsTuple with ``A + 1`` nodes (the last one a zero dummy) and the static
      ``A*(A-1)`` edges; an edge whose sender or receiver is absent is redirected to
      ``dummy -> dummy``. ``edges`` holds the float edge mask ``[E]`` (1 = real edge).
      ``n_node = [A, 1]``, ``n_edge = [#real, #masked]`` (jraph's padding-graph convention).
    """
    chex.assert_rank(nodes, 2)
    num = nodes.shape[0]
    chex.assert_shape(present, (num,))
    senders, receivers = fully_connected_edges(num)
    valid = present[senders] & present[receivers]
    dummy = jnp.int32(num)
    n_real = jnp.sum(valid.astype(jnp.int32))
    return jraph.GraphsTuple(
        nodes=jnp.concatenate([nodes, jnp.zeros((1, nodes.shape[1]), nodes.dtype)], 0),
        edges=valid.astype(nodes.dtype),
        senders=jnp.where(valid, senders, dummy),
        receivers=jnp.where(valid, receivers, dummy),
        n_node=jnp.array([num, 1], jnp.int32),
        n_edge=jnp.stack([n_real, senders.shape[0] - n_real]).astype(jnp.int32),
        globals=None,
    )


def neighbour_mask(present: jax.Array, self_loops: bool = False) -> jax.Array:
    """Dense adjacency ``[A, A]`` (receiver i, sender j) over present nodes."""
    m = present[:, None] & present[None, :]
    if not self_loops:
        m = m & ~jnp.eye(present.shape[0], dtype=bool)
    return m


def _edges_to_dense(values: jax.Array, graph: jraph.GraphsTuple, num: int) -> jax.Array:
    """Scatter per-edge values of a padded graph into ``[num, num]`` (dummy edges dropped)."""
    full = jnp.zeros((num + 1, num + 1), values.dtype)
    full = full.at[graph.receivers, graph.senders].add(values * graph.edges)
    return full[:num, :num]


def _with_self_edges(graph: jraph.GraphsTuple, present: jax.Array) -> jraph.GraphsTuple:
    """``graph`` (from :func:`build_graph`) plus one self edge per present node (absent ones
    redirected to the dummy node)."""
    num = present.shape[0]
    idx = jnp.where(present, jnp.arange(num), num).astype(jnp.int32)
    return graph._replace(
        senders=jnp.concatenate([graph.senders, idx]),
        receivers=jnp.concatenate([graph.receivers, idx]),
        edges=jnp.concatenate([graph.edges, present.astype(graph.edges.dtype)]),
    )


def _check(nodes, present, impl):
    chex.assert_rank(nodes, 2)
    chex.assert_shape(present, (nodes.shape[0],))
    if impl not in GRAPH_IMPLS:
        raise ValueError(f"impl must be one of {GRAPH_IMPLS}, got {impl!r}")


# ----------------------------------------------------------------------------- GAT
class GATLayer(nn.Module):
    """Single-head graph attention (paper eqs. for alpha_ij and v-bar_i).

    ``alpha_ij = softmax_{j in N(i)} LeakyReLU(a^T [W v_i || W v_j])``,
    ``out_i = ELU(sum_j alpha_ij W v_j)``.
    Params: ``W`` (Dense kernel ``[F, features]``), ``a`` ``[2*features]`` (first half
    applies to the receiver, second half to the sender).

    ``relative=True``: the relational, dynamic-attention form of the module docstring; the call
    then needs ``kinematics`` ``[A, K]`` (each node's normalised state; ``r_ij = k_j - k_i``)
    and the params are ``W``, ``Q`` (``[F, features]``), ``U`` (``[K, features]``), all without
    bias, and ``a`` ``[features]``.
    """

    features: int
    impl: str = "dense"
    add_self_edges: bool = False
    negative_slope: float = 0.2
    relative: bool = False

    @nn.compact
    def __call__(self, nodes: jax.Array, present: jax.Array, kinematics: jax.Array | None = None):
        _check(nodes, present, self.impl)
        num = nodes.shape[0]
        h = nn.Dense(self.features, use_bias=False, name="W")(nodes)
        h = jnp.where(present[:, None], h, 0.0)
        if self.relative:
            return self._relative(nodes, h, present, kinematics)
        a = self.param("a", nn.initializers.lecun_normal(), (2 * self.features, 1))[:, 0]
        a_dst, a_src = a[: self.features], a[self.features :]
        leaky = functools.partial(jax.nn.leaky_relu, negative_slope=self.negative_slope)

        if self.impl == "dense":
            mask = neighbour_mask(present, self.add_self_edges)
            logits = leaky((h @ a_dst)[:, None] + (h @ a_src)[None, :])
            logits = jnp.where(mask, logits, _NEG)
            e = jnp.exp(logits - jnp.max(logits, axis=1, keepdims=True)) * mask
            alpha = e / jnp.maximum(jnp.sum(e, axis=1, keepdims=True), 1e-30)
            out = jax.nn.elu(alpha @ h)
        else:
            graph = build_graph(h, present)
            if self.add_self_edges:
                graph = _with_self_edges(graph, present)

            def logit_fn(sent, received, edges):
                del edges
                return leaky(received @ a_dst + sent @ a_src)[:, None]

            gat = jraph.GAT(
                attention_query_fn=lambda x: x,
                attention_logit_fn=logit_fn,
                node_update_fn=jax.nn.elu,
            )
            out = gat(graph).nodes[:num]
            weights = jraph.segment_softmax(
                logit_fn(graph.nodes[graph.senders], graph.nodes[graph.receivers], None)[:, 0],
                graph.receivers,
                num + 1,
            )
            alpha = _edges_to_dense(weights, graph, num)
        out = jnp.where(present[:, None], out, 0.0)
        return out, alpha

    def _relative(self, nodes, h, present, kinematics):
        if kinematics is None:
            raise ValueError("GATLayer(relative=True) needs the nodes' kinematics [A, K]")
        num = nodes.shape[0]
        chex.assert_rank(kinematics, 2)
        chex.assert_shape(kinematics, (num, None))
        q = nn.Dense(self.features, use_bias=False, name="Q")(nodes)
        u = nn.Dense(self.features, use_bias=False, name="U")
        a = self.param("a", nn.initializers.lecun_normal(), (self.features, 1))[:, 0]
        leaky = functools.partial(jax.nn.leaky_relu, negative_slope=self.negative_slope)
        if self.impl == "dense":
            mask = neighbour_mask(present, self.add_self_edges)
            msg = h[None, :, :] + u(kinematics[None, :, :] - kinematics[:, None, :])       # [i, j, F]
            logits = leaky(q[:, None, :] + msg) @ a
            logits = jnp.where(mask, logits, _NEG)
            e = jnp.exp(logits - jnp.max(logits, axis=1, keepdims=True)) * mask
            alpha = e / jnp.maximum(jnp.sum(e, axis=1, keepdims=True), 1e-30)
            out = jax.nn.elu(jnp.einsum("ij,ijf->if", alpha, msg))
        else:
            graph = build_graph(h, present)
            if self.add_self_edges:
                graph = _with_self_edges(graph, present)
            kin = jnp.concatenate([kinematics, jnp.zeros((1, kinematics.shape[1]), kinematics.dtype)], 0)
            qp = jnp.concatenate([q, jnp.zeros((1, self.features), q.dtype)], 0)
            msg = graph.nodes[graph.senders] + u(kin[graph.senders] - kin[graph.receivers])   # [E, F]
            logits = leaky(qp[graph.receivers] + msg) @ a
            weights = jraph.segment_softmax(logits, graph.receivers, num + 1) * graph.edges
            out = jax.nn.elu(jraph.segment_sum(weights[:, None] * msg, graph.receivers, num + 1)[:num])
            alpha = _edges_to_dense(weights, graph, num)
        out = jnp.where(present[:, None], out, 0.0)
        return out, alpha


# ----------------------------------------------------------------------------- GCN
class GCNLayer(nn.Module):
    """Graph convolution (appendix): ``ReLU(D^-1/2 (A + I) D^-1/2 V W)`` over present nodes.

    On the complete graph of ``n`` present nodes every coefficient is ``1/n`` (self included).
    Params: ``W`` (Dense kernel, no bias).
    """

    features: int
    impl: str = "dense"

    @nn.compact
    def __call__(self, nodes: jax.Array, present: jax.Array):
        _check(nodes, present, self.impl)
        num = nodes.shape[0]
        dense = nn.Dense(self.features, use_bias=False, name="W")
        if self.impl == "dense":
            adj = neighbour_mask(present, self_loops=True).astype(nodes.dtype)
            inv_sqrt_deg = jax.lax.rsqrt(jnp.maximum(jnp.sum(adj, axis=1), 1.0))
            coeff = adj * inv_sqrt_deg[:, None] * inv_sqrt_deg[None, :]
            out = jax.nn.relu(coeff @ dense(nodes))
        else:
            graph = build_graph(nodes, present)
            gcn = jraph.GraphConvolution(
                update_node_fn=dense, add_self_edges=True, symmetric_normalization=True
            )
            out = jax.nn.relu(gcn(graph).nodes[:num])
            # coefficients (for inspection): the same normalisation on the padded edges
            deg = jraph.segment_sum(graph.edges, graph.receivers, num + 1)[:num] + 1.0
            deg = jnp.where(present, deg, 1.0)
            inv = jax.lax.rsqrt(deg)
            coeff = _edges_to_dense(
                jnp.ones_like(graph.edges), graph, num
            ) * inv[:, None] * inv[None, :] + jnp.diag(jnp.where(present, 1.0 / deg, 0.0))
        out = jnp.where(present[:, None], out, 0.0)
        return out, coeff


# ----------------------------------------------------------------------------- GraphSAGE
class SAGELayer(nn.Module):
    """GraphSAGE (appendix), mean aggregator:
    ``MSG_i = mean_{j in N(i)} v_j`` (0 if empty), ``out_i = ReLU(W [v_i || MSG_i])``,
    ``out_i <- out_i / ||out_i||_2`` (0 stays 0). Params: ``W`` (Dense kernel
    ``[2F, features]``, no bias).
    """

    features: int
    impl: str = "dense"

    @nn.compact
    def __call__(self, nodes: jax.Array, present: jax.Array):
        _check(nodes, present, self.impl)
        num = nodes.shape[0]
        nodes = jnp.where(present[:, None], nodes, 0.0)
        if self.impl == "dense":
            mask = neighbour_mask(present).astype(nodes.dtype)
            coeff = mask / jnp.maximum(jnp.sum(mask, axis=1, keepdims=True), 1.0)
            msg = coeff @ nodes
        else:
            graph = build_graph(nodes, present)
            msg = jraph.segment_mean(
                graph.nodes[graph.senders], graph.receivers, num + 1
            )[:num]
            cnt = jraph.segment_sum(graph.edges, graph.receivers, num + 1)[:num]
            coeff = _edges_to_dense(
                jnp.ones_like(graph.edges), graph, num
            ) / jnp.maximum(cnt, 1.0)[:, None]
        out = jax.nn.relu(
            nn.Dense(self.features, use_bias=False, name="W")(
                jnp.concatenate([nodes, msg], axis=-1)
            )
        )
        out = out * jax.lax.rsqrt(jnp.maximum(jnp.sum(out**2, axis=-1, keepdims=True), 1e-12))
        out = jnp.where(present[:, None], out, 0.0)
        return out, coeff


GRAPH_LAYERS = {"st_gat": GATLayer, "st_gcn": GCNLayer, "st_sage": SAGELayer}
