"""Encoder: shapes, masking of empty slots, permutation equivariance, counterfactual
independence of the ego row, carry resets, dense == segment, jit + vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import nets
from tests.nets.helpers import make_obs as _make_obs

H = 8
N_VEH, N_PED = 3, 2
A = 1 + N_VEH + N_PED
T = 4


def make_obs(seed=0, steps=T, absent=(), num_veh=N_VEH, num_ped=N_PED):
    """[steps, A, 7] random obs in the simulator layout; `absent` slots empty at all steps."""
    return _make_obs(seed, steps, absent, num_veh, num_ped)


def _scan(enc, params, carry, obs, reset):
    def body(c, xs):
        c, e = enc.apply(params, c, *xs)
        return c, e

    return jax.lax.scan(body, carry, (obs, reset))


def fast_params(module, *args, scale=0.5, seed=0):
    """Random-normal parameters with the shapes of ``module.init(key, *args)``.

    Tracing ``init`` (eval_shape) takes ~0.1 s; compiling it takes ~2 s on this CPU (the
    orthogonal initialisers), so the structural tests use these; real init is tested in
    ``test_real_init`` and the training tests.
    """
    shapes = jax.eval_shape(module.init, jax.random.key(0), *args)
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: jnp.asarray(rng.normal(0, scale, s.shape), s.dtype), shapes)


class Bundle:
    """An encoder with (fast) parameters and a jitted scan over [T, A, 7] sequences."""

    def __init__(self, kind, with_ego=True, graph_impl="dense"):
        self.enc = nets.Encoder(kind=kind, hidden=H, with_ego=with_ego, graph_impl=graph_impl)
        self.params = fast_params(
            self.enc, self.enc.initial_carry(A), make_obs()[0], np.zeros(A, bool))
        self.run_jit = jax.jit(functools.partial(_scan, self.enc))
        self.step = jax.jit(self.enc.apply)

    def run(self, obs, reset=None, carry=None, params=None):
        obs = jnp.asarray(obs)
        if reset is None:
            reset = np.zeros(obs.shape[:2], bool)
        if carry is None:
            carry = self.enc.initial_carry(obs.shape[1])
        return self.run_jit(self.params if params is None else params, carry, obs,
                            jnp.asarray(reset))


@functools.lru_cache(maxsize=None)
def get(kind, with_ego=True, graph_impl="dense"):
    return Bundle(kind, with_ego, graph_impl)


@pytest.fixture(scope="module", params=nets.ENCODER_KINDS)
def bundle(request):
    return get(request.param)


@pytest.fixture(scope="module", params=nets.ENCODER_KINDS)
def cf_bundle(request):
    return get(request.param, with_ego=False)


def fresh_from(obs, k):
    """obs[k:] padded (with obs[:k]) back to length T, so the jitted scan is reused."""
    return np.concatenate([obs[k:], obs[:k]], axis=0)


GRAPH_KINDS = [k for k in nets.ENCODER_KINDS if k != "lstm"]


def test_unknown_kind_rejected():
    with pytest.raises(ValueError, match="kind"):
        nets.Encoder(kind="gat")


def test_real_init():
    b = get("st_gat")
    obs = jnp.asarray(make_obs()[0])
    params = jax.jit(b.enc.init)(jax.random.key(0), b.enc.initial_carry(A), obs,
                                 jnp.zeros(A, bool))
    assert jax.tree.map(jnp.shape, params) == jax.tree.map(jnp.shape, b.params)
    _, emb = b.step(params, b.enc.initial_carry(A), obs, jnp.zeros(A, bool))
    assert np.all(np.isfinite(emb)) and np.any(emb != 0)


def test_shapes(bundle):
    carry, emb = bundle.run(make_obs())
    assert emb.shape == (T, A, 2 * H) and emb.dtype == jnp.float32
    assert jax.tree.map(jnp.shape, carry) == jax.tree.map(jnp.shape, bundle.enc.initial_carry(A))
    assert carry["bottom"][0].shape == (A, H)
    assert np.all(np.isfinite(emb))


def test_type_parameter_sets(bundle):
    for level in ("bottom_lstm", "top_lstm"):
        assert set(bundle.params["params"][level]) == {"ego", "vehicle", "pedestrian"}
    assert ("graph" in bundle.params["params"]) == (bundle.enc.kind != "lstm")


def test_empty_slot_changes_nothing(bundle):
    obs = make_obs(seed=1, absent=(2, 5))
    carry, emb = bundle.run(obs)
    assert np.all(np.asarray(emb)[:, [2, 5]] == 0.0)
    for leaf in jax.tree.leaves(carry):
        assert np.all(np.asarray(leaf)[[2, 5]] == 0.0)
    garbage = obs.copy()
    rng = np.random.default_rng(7)
    garbage[:, [2, 5], :6] = rng.normal(0, 50, (T, 2, 6))  # present stays 0
    carry2, emb2 = bundle.run(garbage)
    np.testing.assert_array_equal(emb, emb2)
    jax.tree.map(np.testing.assert_array_equal, carry, carry2)


def test_permutation_equivariance(bundle):
    obs = make_obs(seed=2, absent=(3,))
    perm = np.array([0, 3, 1, 2, 5, 4])  # shuffle vehicles among themselves, same for peds
    _, emb = bundle.run(obs)
    _, emb_p = bundle.run(obs[:, perm])
    np.testing.assert_allclose(emb_p, np.asarray(emb)[:, perm], atol=1e-5)
    # the heads are row-wise, so inference outputs permute the same way
    isi = nets.InternalStateHead(hidden=H)
    tp = nets.TrajectoryHead(horizon=3, hidden=H)
    e, e_p = emb[-1], emb_p[-1]
    p_isi = fast_params(isi, e[1 : 1 + N_VEH])
    p_tp = fast_params(tp, e, jnp.asarray(obs[-1]))
    veh_perm = perm[1 : 1 + N_VEH] - 1
    for a, b in zip(isi.apply(p_isi, e[1 : 1 + N_VEH]), isi.apply(p_isi, e_p[1 : 1 + N_VEH])):
        np.testing.assert_allclose(b, np.asarray(a)[veh_perm], atol=1e-5)
    mu = tp.apply(p_tp, e, jnp.asarray(obs[-1]))
    mu_p = tp.apply(p_tp, e_p, jnp.asarray(obs[-1, perm]))
    np.testing.assert_allclose(mu_p, np.asarray(mu)[perm], atol=1e-4)


def test_counterfactual_ignores_ego_row(cf_bundle):
    assert "ego" not in cf_bundle.params["params"]["bottom_lstm"]
    obs = make_obs(seed=3)
    carry, emb = cf_bundle.run(obs)
    assert np.all(np.asarray(emb)[:, 0] == 0.0)
    assert np.any(np.asarray(emb)[:, 1:] != 0.0)
    rng = np.random.default_rng(8)
    for variant in range(2):
        other = obs.copy()
        other[:, 0, :4] = rng.normal(0, 30, (T, 4))
        other[:, 0, 6] = float(variant)  # ego present or not: irrelevant
        carry2, emb2 = cf_bundle.run(other)
        np.testing.assert_array_equal(emb, emb2)
        jax.tree.map(np.testing.assert_array_equal, carry, carry2)


def test_ego_matters_with_ego():
    b = get("st_gat")
    obs = make_obs(seed=3)
    other = obs.copy()
    other[:, 0, :2] += 5.0
    _, emb = b.run(obs)
    _, emb2 = b.run(other)
    assert not np.allclose(np.asarray(emb)[:, 1:, H:], np.asarray(emb2)[:, 1:, H:])


@pytest.mark.parametrize("kind", ["lstm", "st_gat"])
def test_reset_restarts_slot(kind):
    b = get(kind)
    obs = make_obs(seed=4)
    k, slot = 2, 1
    reset = np.zeros((T, A), bool)
    reset[k, slot] = True
    _, emb_nr = b.run(obs)
    _, emb_r = b.run(obs, reset)
    _, emb_fresh = b.run(fresh_from(obs, k))  # fresh encoder from the reset step on
    emb_nr, emb_r, emb_fresh = map(np.asarray, (emb_nr, emb_r, emb_fresh))
    others = [i for i in range(A) if i != slot]
    np.testing.assert_array_equal(emb_r[:k], emb_nr[:k])  # before the reset: unchanged
    assert not np.allclose(emb_r[k:, slot], emb_nr[k:, slot])  # memory was wiped
    if kind == "lstm":  # no message passing: the whole row equals a fresh run
        np.testing.assert_allclose(emb_r[k:, slot], emb_fresh[: T - k, slot], atol=1e-6)
        np.testing.assert_allclose(emb_r[:, others], emb_nr[:, others], atol=1e-6)
    else:  # bottom level is per slot; the top level also hears the neighbours
        np.testing.assert_allclose(emb_r[k:, slot, :H], emb_fresh[: T - k, slot, :H], atol=1e-6)
        np.testing.assert_allclose(emb_r[:, others, :H], emb_nr[:, others, :H], atol=1e-6)


def test_absent_slot_restarts_fresh():
    b = get("lstm")
    obs = make_obs(seed=5)
    obs[1, 2] = 0.0  # slot 2 empty at step 1, a new agent there from step 2 (no reset flag)
    _, emb = b.run(obs)
    _, emb_fresh = b.run(fresh_from(obs, 2))
    np.testing.assert_allclose(np.asarray(emb)[2:, 2], np.asarray(emb_fresh)[: T - 2, 2],
                               atol=1e-6)


def test_reset_top_level_too():
    # a reset at step k restarts both levels: slot 4's final carry equals a fresh run's
    b = get("lstm")
    obs = make_obs(seed=6)
    k = 1
    reset = np.zeros((T, A), bool)
    reset[k, 4] = True
    carry_r, _ = b.run(obs, reset)
    fresh = fresh_from(obs, k)
    # run the fresh sequence step by step for exactly T - k steps
    carry_f = b.enc.initial_carry(A)
    for t in range(T - k):
        carry_f, _ = b.step(b.params, carry_f, jnp.asarray(fresh[t]), jnp.zeros(A, bool))
    for lr, lf in zip(jax.tree.leaves(carry_r), jax.tree.leaves(carry_f)):
        np.testing.assert_allclose(np.asarray(lr)[4], np.asarray(lf)[4], atol=1e-6)


@pytest.mark.parametrize("kind", GRAPH_KINDS)
def test_dense_equals_segment(kind):
    dense = get(kind)
    seg = get(kind, graph_impl="segment")
    obs = make_obs(seed=9, absent=(4,))
    _, emb_d = dense.run(obs)
    _, emb_s = seg.run(obs, params=dense.params)
    np.testing.assert_allclose(emb_d, emb_s, atol=1e-5)


def test_attention_sums_to_one():
    enc = nets.Encoder(kind="st_gat", hidden=H)
    obs = jnp.asarray(make_obs(seed=10, absent=(2,))[0])
    carry = enc.initial_carry(A)
    params = get("st_gat").params
    _, emb, alpha = jax.jit(functools.partial(enc.apply, return_attention=True))(
        params, carry, obs, jnp.zeros(A, bool))
    alpha = np.asarray(alpha)
    present = np.ones(A, bool)
    present[2] = False
    np.testing.assert_allclose(alpha[present].sum(1), 1.0, atol=1e-5)
    assert np.all(alpha[2] == 0) and np.all(alpha[:, 2] == 0) and np.all(np.diag(alpha) == 0)


def test_vmap_matches_loop():
    b = get("st_gat")
    batch = np.stack([make_obs(seed=s, absent=ab)[0] for s, ab in ((11, ()), (12, (1,)), (13, (5, 0)))])
    reset = np.zeros((3, A), bool)
    reset[1, 3] = True
    carry = jax.tree.map(lambda x: jnp.broadcast_to(x, (3,) + x.shape), b.enc.initial_carry(A))
    carry = jax.tree.map(lambda x: x + 0.3, carry)
    step = jax.jit(jax.vmap(b.enc.apply, in_axes=(None, 0, 0, 0)))
    new_carry, emb = step(b.params, carry, jnp.asarray(batch), jnp.asarray(reset))
    assert emb.shape == (3, A, 2 * H)
    for i in range(3):
        c_i = jax.tree.map(lambda x: x[i], carry)
        c1, e1 = b.step(b.params, c_i, jnp.asarray(batch[i]), jnp.asarray(reset[i]))
        np.testing.assert_allclose(emb[i], e1, atol=1e-5)
        for x, y in zip(jax.tree.leaves(new_carry), jax.tree.leaves(c1)):
            np.testing.assert_allclose(np.asarray(x)[i], y, atol=1e-5)


def test_other_slot_counts():
    # any A: a lone ego, and a scene with 5 vehicles and no pedestrians
    for nv, npd in ((0, 0), (5, 0)):
        enc = nets.Encoder(kind="st_gat", hidden=H)
        obs = jnp.asarray(make_obs(seed=14, num_veh=nv, num_ped=npd)[0])
        num = obs.shape[0]
        carry = enc.initial_carry(num)
        params = fast_params(enc, carry, obs, jnp.zeros(num, bool))
        _, emb = jax.jit(enc.apply)(params, carry, obs, jnp.zeros(num, bool))
        assert emb.shape == (num, 2 * H) and np.all(np.isfinite(emb))


@pytest.mark.parametrize("with_ego", [True, False])
def test_fixed_slot_layout_fast_path_matches_column_types(with_ego):
    """The per-type block path (slot_layout) gives the generic path's outputs on simulator
    observations, with the same parameters."""
    import jaxnav

    env = jaxnav.make("four_way", n_vehicles=5, n_pedestrians=3)
    obs, st = env.reset(jax.random.key(0))
    obs2, *_ = env.step(jax.random.key(1), st, 2)
    a = obs.shape[0]
    generic = nets.Encoder(kind="st_gat", hidden=8, with_ego=with_ego)
    fast = nets.Encoder(kind="st_gat", hidden=8, with_ego=with_ego, slot_layout=(5, 3))
    carry = generic.initial_carry(a)
    reset = jnp.zeros(a, bool)
    variables = generic.init(jax.random.key(2), carry, obs, reset)
    c1, e1 = generic.apply(variables, carry, obs, reset)
    c2, e2 = fast.apply(variables, carry, obs, reset)
    np.testing.assert_allclose(np.asarray(e1), np.asarray(e2), rtol=1e-5, atol=1e-6)
    _, e1b = generic.apply(variables, c1, obs2, reset)
    _, e2b = fast.apply(variables, c2, obs2, reset)
    np.testing.assert_allclose(np.asarray(e1b), np.asarray(e2b), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="slot_layout"):
        nets.Encoder(hidden=8, slot_layout=(4, 3)).apply(variables, carry, obs, reset)


def test_velocity_change_by_hand():
    # slot 0: seen before at (1, 2) m/s, now (1.3, 1.9) -> dv (0.3, -0.1) / DV_SCALE;
    # slot 1: first observation (prev invalid) -> 0; slot 2: absent -> 0 and no valid prev
    obs = np.zeros((3, 7), np.float32)
    obs[0, 2:4], obs[1, 2:4], obs[2, 2:4] = (1.3, 1.9), (5.0, 0.0), (7.0, 7.0)
    prev = np.array([[1.0, 2.0, 1.0], [0.0, 0.0, 0.0], [6.0, 6.0, 1.0]], np.float32)
    present = np.array([True, True, False])
    dv, new_prev = nets.encoder.velocity_change(jnp.asarray(obs), jnp.asarray(prev), jnp.asarray(present))
    np.testing.assert_allclose(np.asarray(dv), [[0.3 / nets.encoder.DV_SCALE, -0.1 / nets.encoder.DV_SCALE],
                                                [0, 0], [0, 0]], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(new_prev), [[1.3, 1.9, 1.0], [5.0, 0.0, 1.0], [0, 0, 0]], rtol=1e-6)


def test_motion_inputs_read_the_velocity_change_and_restart():
    enc = nets.Encoder(kind="lstm", hidden=H, motion_inputs=True)
    obs = make_obs(seed=11)
    carry0 = enc.initial_carry(A)
    assert carry0["prev"].shape == (A, 3)
    params = fast_params(enc, carry0, obs[0], np.zeros(A, bool))
    assert params["params"]["bottom_lstm"]["vehicle"]["kernel_in"].shape == (6, 4 * H)   # 4 kinematics + dv
    run = jax.jit(functools.partial(_scan, enc))
    none = np.zeros((T, A), bool)
    carry, emb = run(params, carry0, jnp.asarray(obs), jnp.asarray(none))
    present = obs[-1, :, 6] > 0.5
    np.testing.assert_array_equal(np.asarray(carry["prev"])[present, :2], obs[-1, present, 2:4])
    # the same positions and velocities at step 2 after a different velocity at step 1: a
    # different embedding at step 2 (the change of velocity is read) ...
    obs2 = obs.copy()
    obs2[1, 1, 2:4] += 0.5
    _, emb2 = run(params, carry0, jnp.asarray(obs2), jnp.asarray(none))
    assert not np.allclose(np.asarray(emb2)[2, 1], np.asarray(emb)[2, 1])
    # ... but a reset of slot 1 at step 2 forgets step 1 entirely: equal to a fresh run
    reset = none.copy()
    reset[2, 1] = True
    _, e_a = run(params, carry0, jnp.asarray(obs), jnp.asarray(reset))
    _, e_b = run(params, carry0, jnp.asarray(obs2), jnp.asarray(reset))
    np.testing.assert_allclose(np.asarray(e_a)[2:, 1], np.asarray(e_b)[2:, 1], atol=1e-6)
    _, e_fresh = run(params, carry0, jnp.asarray(fresh_from(obs, 2)), jnp.asarray(none))
    np.testing.assert_allclose(np.asarray(e_a)[2:, 1], np.asarray(e_fresh)[:T - 2, 1], atol=1e-6)


def test_relative_edges_wiring():
    with pytest.raises(ValueError, match="relative_edges"):
        nets.Encoder(kind="st_gcn", relative_edges=True)
    enc = nets.Encoder(kind="st_gat", hidden=H, relative_edges=True)
    obs = make_obs(seed=12, absent=(3,))
    params = fast_params(enc, enc.initial_carry(A), obs[0], np.zeros(A, bool))
    assert set(params["params"]["graph"]) == {"W", "Q", "U", "a"}
    run = jax.jit(functools.partial(_scan, enc))
    none = jnp.zeros((T, A), bool)
    _, emb = run(params, enc.initial_carry(A), jnp.asarray(obs), none)
    emb = np.asarray(emb)
    assert np.all(emb[:, 3] == 0) and np.all(np.isfinite(emb))
    # the top level hears where the others are relative to it: moving slot 1 alone changes
    # slot 2's top-level embedding at the same step, leaves its bottom level alone
    obs2 = obs.copy()
    obs2[0, 1, 0] += 3.0
    _, emb2 = run(params, enc.initial_carry(A), jnp.asarray(obs2), none)
    emb2 = np.asarray(emb2)
    np.testing.assert_array_equal(emb2[0, 2, :H], emb[0, 2, :H])
    assert not np.allclose(emb2[0, 2, H:], emb[0, 2, H:])


@pytest.mark.parametrize("kind,with_ego", [("st_gat", True), ("st_gcn", False), ("lstm", True)])
def test_encode_sequence_is_the_encoder_stepped(kind, with_ego):
    """encode_sequence (levels scanned separately, the graph on all steps, the LSTM's own
    gradient) gives the step-by-step encoder's embeddings, final carry and parameter gradients,
    with slots that come and go, resets and a busy initial carry."""
    enc = nets.Encoder(kind=kind, hidden=H, with_ego=with_ego, slot_layout=(N_VEH, N_PED))
    steps, batch = 6, 2
    obs = np.stack([make_obs(seed=s, steps=steps) for s in range(batch)], axis=1)   # [T, B, A, 7]
    obs[2:4, 0, 2] = 0.0                     # vehicle slot 2 of scene 0 leaves for two steps
    obs[:3, 1, 5] = 0.0                      # pedestrian slot 5 of scene 1 enters at t = 3
    obs = jnp.asarray(obs)
    rng = np.random.default_rng(1)
    reset = jnp.asarray(rng.random((steps, batch, A)) < 0.2)
    params = fast_params(enc, enc.initial_carry(A), obs[0, 0], np.zeros(A, bool))["params"]
    carry0 = jax.tree.map(lambda x: jnp.asarray(rng.normal(0, 0.5, (batch,) + x.shape), jnp.float32),
                          enc.initial_carry(A))

    def stepped(p):
        step = jax.vmap(lambda c, o, r: enc.apply({"params": p}, c, o, r))
        return jax.lax.scan(lambda c, xs: step(c, *xs), carry0, (obs, reset))

    sequence = lambda p: nets.encode_sequence(enc, p, carry0, obs, reset, tile=3)
    loss = lambda f: lambda p: jnp.sum(jnp.sin(3.0 * f(p)[1])) + sum(jnp.sum(x) for x in jax.tree.leaves(f(p)[0]))

    @jax.jit                                 # one compile: faster than the ops one by one
    def both(p):
        return stepped(p), sequence(p), jax.grad(loss(stepped))(p), jax.grad(loss(sequence))(p)

    (want_carry, want), (got_carry, got), g_want, g_got = both(params)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree.leaves(got_carry), jax.tree.leaves(want_carry)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree.leaves(g_got), jax.tree.leaves(g_want)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
