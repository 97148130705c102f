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


def _relative(impl, num=6, absent=(2,), seed=0):
    x, present = _inputs(num, absent, seed)
    kin = jnp.where(present[:, None], jax.random.normal(jax.random.key(seed + 1), (num, 4)), 0.0)
    layer = graph.GATLayer(H, impl=impl, relative=True)
    params = layer.init(jax.random.key(3), x, present, kin)
    return layer, params, x, present, kin


def test_relative_gat_dense_matches_segment_and_masks():
    d, params, x, present, kin = _relative("dense")
    for self_edges in (True, False):             # the default (no self loops) last: its outputs are checked below
        d = graph.GATLayer(H, relative=True, add_self_edges=self_edges)
        s = graph.GATLayer(H, impl="segment", relative=True, add_self_edges=self_edges)
        out_d, a_d = d.apply(params, x, present, kin)
        out_s, a_s = s.apply(params, x, present, kin)
        np.testing.assert_allclose(np.asarray(out_d), np.asarray(out_s), atol=1e-5)
        np.testing.assert_allclose(np.asarray(a_d), np.asarray(a_s), atol=1e-6)
        assert np.all((np.diag(np.asarray(a_d)) > 0) == (np.asarray(present) & self_edges))
    assert set(params["params"]) == {"W", "Q", "U", "a"}
    a = np.asarray(a_d)
    np.testing.assert_allclose(a[np.asarray(present)].sum(1), 1.0, atol=1e-6)
    assert np.all(a[2] == 0) and np.all(a[:, 2] == 0) and np.all(np.diag(a) == 0)
    assert np.all(np.asarray(out_d)[2] == 0)


def test_relative_gat_hears_relative_kinematics_and_attends_per_receiver():
    layer, params, x, present, kin = _relative("dense", absent=())
    out, alpha = layer.apply(params, x, present, kin)
    # shifting every node's kinematics by the same amount changes no relative one: nothing moves
    out2, alpha2 = layer.apply(params, x, present, kin + 0.7)
    np.testing.assert_allclose(np.asarray(out2), np.asarray(out), atol=1e-5)
    # moving one sender changes what every receiver hears from it
    out3, _ = layer.apply(params, x, present, kin.at[4].add(1.0))
    assert np.all(np.abs(np.asarray(out3) - np.asarray(out))[[0, 1, 2, 3, 5]].max(1) > 1e-4)


def test_relative_gat_picks_a_neighbour_per_receiver_by_hand():
    # W = Q = 0 and U, a chosen so the logit of j -> i is -0.8 * 5 |x_j - x_i|: every node attends
    # to its nearest neighbour in x, a different sender for different receivers — which the
    # paper's additive logits (one ranking of the senders for all receivers) cannot do.
    num = 4
    x = jnp.ones((num, 3))
    present = jnp.ones(num, bool)
    kin = jnp.zeros((num, 4)).at[:, 0].set(jnp.array([0.0, 1.0, 5.0, 6.0]))
    layer = graph.GATLayer(H, relative=True)
    params = jax.tree.map(jnp.zeros_like, layer.init(jax.random.key(0), x, present, kin))
    p = params["params"]
    p["U"]["kernel"] = p["U"]["kernel"].at[0, 0].set(5.0).at[0, 1].set(-5.0)
    p["a"] = p["a"].at[0, 0].set(-1.0).at[1, 0].set(-1.0)
    out, alpha = layer.apply(params, x, present, kin)
    assert np.asarray(alpha).argmax(1).tolist() == [1, 0, 3, 2]
    # the message carries the relative position: node 0 hears +1 m (its neighbour ahead), node 1 -1 m
    w = np.asarray(alpha)
    expect = np.einsum("ij,ij->i", w, 5.0 * (np.asarray(kin)[None, :, 0] - np.asarray(kin)[:, None, 0]))
    np.testing.assert_allclose(np.asarray(out)[:, 0], np.where(expect > 0, expect, np.expm1(expect)), rtol=1e-5)


def test_relative_gat_needs_kinematics():
    x, present = _inputs()
    with pytest.raises(ValueError, match="kinematics"):
        graph.GATLayer(H, relative=True).init(jax.random.key(0), x, present)
