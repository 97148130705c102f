"""Message-passing layers: dense == jraph segment reference, masking, attention, edge cases."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.nets import graph

H = 8
LAYERS = [graph.GATLayer, graph.GCNLayer, graph.SAGELayer]


def _inputs(num=6, absent=(2,), seed=0):
    x = jax.random.normal(jax.random.key(seed), (num, 5))
    present = np.ones(num, bool)
    present[list(absent)] = False
    x = jnp.where(jnp.asarray(present)[:, None], x, 0.0)
    return x, jnp.asarray(present)


def test_fully_connected_edges():
    s, r = graph.fully_connected_edges(4)
    assert len(s) == len(r) == 12
    assert not np.any(s == r)
    assert len(set(zip(s.tolist(), r.tolist()))) == 12
    assert np.all(np.diff(r) >= 0)  # receiver-major


def test_build_graph_masks_absent_edges():
    x, present = _inputs(num=4, absent=(1,))
    g = graph.build_graph(x, present)
    assert g.nodes.shape == (5, 5)
    real = np.asarray(g.edges) > 0
    assert real.sum() == 3 * 2  # 3 present nodes, complete directed graph
    assert np.all(np.asarray(g.senders)[~real] == 4)
    assert np.all(np.asarray(g.receivers)[~real] == 4)
    assert not np.any(np.asarray(g.senders)[real] == 1)
    assert not np.any(np.asarray(g.receivers)[real] == 1)
    np.testing.assert_array_equal(np.asarray(g.n_edge), [6, 6])


@pytest.mark.parametrize("layer_cls", LAYERS)
def test_dense_matches_segment(layer_cls):
    x, present = _inputs(num=6, absent=(2, 5))
    dense = layer_cls(H, impl="dense")
    seg = layer_cls(H, impl="segment")
    params = jax.jit(dense.init)(jax.random.key(1), x, present)
    out_d, c_d = dense.apply(params, x, present)
    out_s, c_s = seg.apply(params, x, present)
    np.testing.assert_allclose(out_d, out_s, atol=1e-5)
    np.testing.assert_allclose(c_d, c_s, atol=1e-6)
    # absent rows are exactly 0 and absent nodes get/receive no weight
    for a in (2, 5):
        assert np.all(np.asarray(out_d)[a] == 0.0)
        assert np.all(np.asarray(c_d)[a] == 0.0) and np.all(np.asarray(c_d)[:, a] == 0.0)


@pytest.mark.parametrize("impl", graph.GRAPH_IMPLS)
def test_gat_attention_normalised_over_present_neighbours(impl):
    x, present = _inputs(num=7, absent=(0, 4))
    layer = graph.GATLayer(H, impl=impl)
    params = jax.jit(layer.init)(jax.random.key(2), x, present)
    _, alpha = layer.apply(params, x, present)
    alpha = np.asarray(alpha)
    p = np.asarray(present)
    np.testing.assert_allclose(alpha[p].sum(axis=1), 1.0, atol=1e-5)
    assert np.all(np.diag(alpha) == 0.0)  # no self loops (paper: neighbours only)
    assert np.all(alpha[~p] == 0.0) and np.all(alpha[:, ~p] == 0.0)
    assert np.all(alpha >= 0.0)


@pytest.mark.parametrize("impl", graph.GRAPH_IMPLS)
@pytest.mark.parametrize("layer_cls", LAYERS)
def test_isolated_node_is_finite(layer_cls, impl):
    # a single present node (no present neighbour), and the one-node graph
    for num, absent in ((4, (1, 2, 3)), (1, ())):
        x, present = _inputs(num=num, absent=absent)
        layer = layer_cls(H, impl=impl)
        params = jax.jit(layer.init)(jax.random.key(3), x, present)
        out, coeff = jax.jit(layer.apply)(params, x, present)
        assert out.shape == (num, H) and coeff.shape == (num, num)
        assert np.all(np.isfinite(out))
        if layer_cls is graph.GATLayer:
            np.testing.assert_array_equal(out, 0.0)  # sigma(empty sum) = 0
        grads = jax.jit(jax.grad(lambda p: jnp.sum(layer.apply(p, x, present)[0] ** 2)))(params)
        assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))


def test_gcn_coefficients_are_symmetric_normalised():
    x, present = _inputs(num=5, absent=(3,))
    layer = graph.GCNLayer(H)
    params = jax.jit(layer.init)(jax.random.key(4), x, present)
    _, coeff = layer.apply(params, x, present)
    expected = np.outer(np.asarray(present), np.asarray(present)) / 4.0  # 4 present, self incl.
    np.testing.assert_allclose(coeff, expected, atol=1e-6)


def test_sage_output_unit_norm():
    x, present = _inputs(num=5, absent=(3,))
    layer = graph.SAGELayer(H)
    params = jax.jit(layer.init)(jax.random.key(5), x, present)
    out, coeff = layer.apply(params, x, present)
    norms = np.linalg.norm(np.asarray(out), axis=1)
    p = np.asarray(present)
    assert np.all((np.abs(norms[p] - 1.0) < 1e-5) | (norms[p] == 0.0))
    np.testing.assert_allclose(np.asarray(coeff)[p].sum(1), 1.0, atol=1e-6)
