"""Policy: distance ordering, feature attachment, actor/critic split, reset, jit + vmap."""


import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxnav import nets

H = 8


def row(x, y, vx=0.0, vy=0.0, kind="veh", present=True):
    if not present:
        return [0.0] * 7
    return [x, y, vx, vy, float(kind == "veh"), float(kind == "ped"), 1.0]


@pytest.fixture(scope="module")
def scene():
    # slots: 0 ego, 1..3 vehicles, 4..5 pedestrians
    return jnp.array([
        row(10.0, 10.0),                  # 0 ego
        row(20.0, 10.0, 5.0),             # 1 vehicle, d = 10
        row(0.0, 0.0, present=False),     # 2 empty
        row(13.0, 14.0),                  # 3 vehicle, d = 5
        row(11.0, 10.0, kind="ped"),      # 4 pedestrian, d = 1
        row(6.0, 7.0, kind="ped"),        # 5 pedestrian, d = 5 (tie with 3: slot order)
    ], jnp.float32)


EXPECTED_ORDER = [0, 4, 3, 5, 1, 2]


def test_order_by_distance_hand_built(scene):
    np.testing.assert_array_equal(nets.distance_order(scene), EXPECTED_ORDER)
    slot_id = jnp.arange(6, dtype=jnp.float32)[:, None]
    ordered = nets.order_by_distance(scene, slot_id)
    assert ordered.shape == (6, 8)
    np.testing.assert_array_equal(ordered[:, 7], EXPECTED_ORDER)
    np.testing.assert_array_equal(ordered[:, :7], scene[np.array(EXPECTED_ORDER)])
    assert nets.order_by_distance(scene).shape == (6, 7)


def test_order_ego_first_even_if_others_coincide(scene):
    s = scene.at[1, :2].set(scene[0, :2])  # a vehicle exactly on the ego
    assert int(nets.distance_order(s)[0]) == 0 and int(nets.distance_order(s)[1]) == 1


def test_policy_features(scene):
    isi_n = jnp.arange(12, dtype=jnp.float32).reshape(3, 4) + 1.0  # [N=3, 4] for slots 1..3
    w = jnp.array([9.0, 1.0, 5.0, np.e - 1.0, 3.0, 0.0])
    f = np.asarray(nets.policy_features(scene, isi_n, w))
    assert f.shape == (6, nets.POLICY_ROW_FEATURES)
    np.testing.assert_allclose(f[1, :4], [20 / 30, 10 / 30, 5 / 10, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(f[1, 7:11], isi_n[0])
    np.testing.assert_array_equal(f[3, 7:11], isi_n[2])
    np.testing.assert_array_equal(f[[0, 2, 4, 5], 7:11], 0.0)  # ego, empty, pedestrians
    np.testing.assert_allclose(f[:, 11], [0.0, np.log(2.0), 0.0, 1.0, np.log(4.0), 0.0],
                               rtol=1e-6)
    np.testing.assert_array_equal(f[2], 0.0)
    # [A, 4] aligned with the slots gives the same
    isi_a = jnp.zeros((6, 4)).at[1:4].set(isi_n)
    np.testing.assert_array_equal(nets.policy_features(scene, isi_a, w), f)
    np.testing.assert_array_equal(nets.policy_features(scene)[:, 7:], 0.0)


@pytest.fixture(scope="module")
def policy(scene):
    pol = nets.Policy(hidden=H)
    params = jax.jit(pol.init)(jax.random.key(0), pol.initial_carry(), scene, jnp.bool_(False))
    apply = jax.jit(pol.apply)
    return pol, params, apply


def test_policy_outputs_and_param_split(policy, scene):
    pol, params, apply = policy
    assert set(params["params"]) == {"actor", "critic"}
    assert "lstm" in params["params"]["actor"] and "lstm" in params["params"]["critic"]
    carry, logits, value = apply(params, pol.initial_carry(), scene, jnp.bool_(False))
    assert logits.shape == (nets.NUM_ACTIONS,) and value.shape == ()
    assert jax.tree.map(jnp.shape, carry) == jax.tree.map(jnp.shape, pol.initial_carry())
    dist = nets.action_distribution(logits)
    a = dist.sample(seed=jax.random.key(1))
    assert a.shape == () and 0 <= int(a) < 3
    np.testing.assert_allclose(np.exp(dist.log_prob(jnp.arange(3))).sum(), 1.0, rtol=1e-5)
    # the value depends on critic parameters only, the logits on actor parameters only
    g = jax.grad(lambda p: apply(p, pol.initial_carry(), scene, jnp.bool_(False))[2])(params)
    assert all(np.all(np.asarray(x) == 0) for x in jax.tree.leaves(g["params"]["actor"]))
    assert any(np.any(np.asarray(x) != 0) for x in jax.tree.leaves(g["params"]["critic"]))


@pytest.mark.parametrize("which", ["policy", "att_policy"])
def test_policy_reset(which, request, scene):
    """reset restarts both carries before reading obs (flat and ego-attention inputs)."""
    pol, params, apply = request.getfixturevalue(which)
    busy = jax.tree.map(lambda x: x + 0.7, pol.initial_carry())
    c0, l0, v0 = apply(params, pol.initial_carry(), scene, jnp.bool_(False))
    c1, l1, v1 = apply(params, busy, scene, jnp.bool_(True))
    np.testing.assert_allclose(l0, l1, atol=1e-6)
    np.testing.assert_allclose(v0, v1, atol=1e-6)
    _, l2, _ = apply(params, busy, scene, jnp.bool_(False))
    assert not np.allclose(l0, l2)


def test_policy_invariant_to_slot_permutation(policy, scene):
    """Features travel with their agent, then ordering by distance undoes a slot shuffle."""
    pol, params, apply = policy
    isi = jnp.eye(4)[:3]  # vehicle slots 1..3
    w = jnp.array([0.0, 1.0, 0.0, 2.0, 3.0, 4.0])
    perm = np.array([0, 3, 2, 1, 5, 4])
    _, l, v = apply(params, pol.initial_carry(), scene, jnp.bool_(False), isi, w)
    isi_a = jnp.zeros((6, 4)).at[1:4].set(isi)
    _, lp, vp = apply(params, pol.initial_carry(), scene[perm], jnp.bool_(False),
                      isi_a[perm], w[perm])
    # slots 3 and 5 tie at d = 5: swapping peds with vehicles would swap them, so perm keeps
    # 3 before 5 in slot order (3 -> slot 1, 5 -> slot 4)
    np.testing.assert_allclose(l, lp, atol=1e-6)
    np.testing.assert_allclose(v, vp, atol=1e-6)
    _, l_no, _ = apply(params, pol.initial_carry(), scene, jnp.bool_(False))
    assert not np.allclose(l, l_no)  # the extra features are read


def test_policy_vmap_and_value_step(policy, scene):
    pol, params, _ = policy
    batch = jnp.stack([scene, scene.at[:, :2].add(1.0), scene.at[3].set(0.0)])
    carry = jax.tree.map(lambda x: jnp.broadcast_to(x, (3,) + x.shape), pol.initial_carry())
    resets = jnp.array([True, False, True])
    step = jax.vmap(pol.apply, in_axes=(None, 0, 0, 0))
    new_carry, logits, values = jax.jit(step)(params, carry, batch, resets)
    assert logits.shape == (3, 3) and values.shape == (3,)
    returns = jnp.array([1.0, -1.0, 0.5])

    # separate optimisers per subtree, as the trainer does (lr 1e-4 actor, 1e-3 critic)
    labels = {"params": {"actor": "actor", "critic": "critic"}}
    tx = optax.multi_transform({"actor": optax.adam(1e-4), "critic": optax.adam(1e-2)}, labels)

    @jax.jit
    def train(p):
        def loss(p):
            _, _, v = step(p, carry, batch, resets)
            return jnp.mean((v - returns) ** 2)

        def body(c, _):
            p, s = c
            l, g = jax.value_and_grad(loss)(p)
            u, s = tx.update(g, s, p)
            return (optax.apply_updates(p, u), s), l

        (p, _), ls = jax.lax.scan(body, (p, tx.init(p)), None, length=30)
        return p, ls

    new_params, losses = train(params)
    assert losses[-1] < 0.9 * losses[0]
    same_actor = jax.tree.map(lambda a, b: bool(np.all(a == b)),
                              params["params"]["actor"], new_params["params"]["actor"])
    assert all(jax.tree.leaves(same_actor))  # zero grads -> adam leaves actor unchanged


# --- ego-attention input (Policy(arch="ego_attention")) -------------------------------------


def test_attention_rows_hand_built(scene):
    rows = nets.policy_features(scene)
    att = np.asarray(nets.attention_rows(rows))
    assert att.shape == (6, nets.ATTENTION_ROW_FEATURES)
    np.testing.assert_array_equal(att[:, :nets.POLICY_ROW_FEATURES], rows)
    # vehicle 1 at (20, 10, vx 5) relative to the ego at (10, 10, 0): [10/30, 0, 5/10, 0]
    np.testing.assert_allclose(att[1, 12:16], [10 / 30, 0.0, 0.5, 0.0], rtol=1e-6)
    np.testing.assert_allclose(att[5, 12:14], [-4 / 30, -3 / 30], rtol=1e-6)
    np.testing.assert_array_equal(att[0, 12:16], 0.0)      # the ego relative to itself
    np.testing.assert_array_equal(att[2], 0.0)             # an empty slot stays all zero
    np.testing.assert_array_equal(att[:, 16], [1, 0, 0, 0, 0, 0])


@pytest.fixture(scope="module")
def att_policy(scene):
    pol = nets.Policy(hidden=H, arch="ego_attention")
    params = jax.jit(pol.init)(jax.random.key(0), pol.initial_carry(), scene, jnp.bool_(False))
    return pol, params, jax.jit(pol.apply)


def test_attention_policy_params_and_split(att_policy, scene):
    pol, params, apply = att_policy
    assert set(params["params"]) == {"actor", "critic"}
    assert {"attention", "lstm"} <= set(params["params"]["actor"])
    # the LSTM reads concat(ego embedding, attended): 2 * hidden wide
    assert params["params"]["actor"]["lstm"]["ii"]["kernel"].shape[0] == 2 * H
    g = jax.grad(lambda p: apply(p, pol.initial_carry(), scene, jnp.bool_(False))[2])(params)
    assert all(np.all(np.asarray(x) == 0) for x in jax.tree.leaves(g["params"]["actor"]))


def test_attention_policy_ignores_slot_order_and_empty_slots(att_policy, scene):
    """Any shuffle of the non-ego slots (ties included) and extra empty slots change nothing."""
    pol, params, apply = att_policy
    isi = jnp.zeros((6, 4)).at[1:4].set(jnp.eye(4)[:3])
    w = jnp.array([0.0, 1.0, 0.0, 2.0, 3.0, 4.0])
    _, l, v = apply(params, pol.initial_carry(), scene, jnp.bool_(False), isi, w)
    perm = np.array([0, 5, 3, 4, 2, 1])
    _, lp, vp = apply(params, pol.initial_carry(), scene[perm], jnp.bool_(False), isi[perm], w[perm])
    np.testing.assert_allclose(l, lp, atol=1e-6)
    np.testing.assert_allclose(v, vp, atol=1e-6)
    pad = jnp.concatenate([scene, jnp.zeros((3, 7))])
    _, lpad, vpad = jax.jit(pol.apply)(params, pol.initial_carry(), pad, jnp.bool_(False),
                                       jnp.concatenate([isi, jnp.zeros((3, 4))]),
                                       jnp.concatenate([w, jnp.zeros(3)]))
    np.testing.assert_allclose(l, lpad, atol=1e-6)
    np.testing.assert_allclose(v, vpad, atol=1e-6)
    _, l_no, _ = apply(params, pol.initial_carry(), scene, jnp.bool_(False))
    assert not np.allclose(l, l_no)                        # internal states are read
    moved = scene.at[1, 0].add(3.0)
    _, l_mv, _ = apply(params, pol.initial_carry(), moved, jnp.bool_(False), isi, w)
    assert not np.allclose(l, l_mv)                        # other agents' positions are read


def test_unknown_policy_arch_is_a_clear_error(scene):
    with pytest.raises(ValueError, match="arch"):
        bad = nets.Policy(hidden=H, arch="transformer")
        bad.init(jax.random.key(0), bad.initial_carry(), scene, jnp.bool_(False))


# --- sequences and the regrouped attention ------------------------------------------------------


def test_ego_attention_equals_the_keys_and_values_form(att_policy, scene):
    """The attention computes W_k^T q . e_a and W_v^T (sum_a att e_a); by hand with the keys and
    values of every row formed explicitly (the textbook form) the output is the same."""
    pol, params, _ = att_policy
    p = params["params"]["actor"]["attention"]
    rows = nets.attention_rows(nets.policy_features(scene))
    got = np.asarray(nets.EgoAttention(H).apply({"params": p}, rows))
    r = np.asarray(rows, np.float64)
    dense = lambda name, x: x @ np.asarray(p[name]["kernel"], np.float64) + (
        np.asarray(p[name]["bias"], np.float64) if "bias" in p[name] else 0.0)
    e = np.tanh(dense("row_out", np.tanh(dense("row_in", r))))
    heads, d = nets.policy.ATTENTION_HEADS, H // nets.policy.ATTENTION_HEADS
    q = dense("query", e[0]).reshape(heads, d)
    k = dense("key", e).reshape(-1, heads, d)
    v = dense("value", e).reshape(-1, heads, d)
    score = np.einsum("hd,ahd->ha", q, k) / np.sqrt(d)
    present = r[:, 6] > 0.5
    present[0] = True
    score = np.where(present[None], score, -np.inf)
    att = np.exp(score - score.max(-1, keepdims=True))
    att /= att.sum(-1, keepdims=True)
    out = dense("merge", np.einsum("ha,ahd->hd", att, v).reshape(-1))
    np.testing.assert_allclose(got, np.concatenate([e[0], out]), rtol=1e-5, atol=1e-6)
    # leading batch axes: the same as one call per scene
    batch = jnp.stack([rows, rows.at[1, 0].add(0.5)])
    np.testing.assert_allclose(nets.EgoAttention(H).apply({"params": p}, batch)[0], got, rtol=1e-6, atol=1e-7)


def test_lstm_sequence_is_the_cell_stepped():
    """lstm_sequence (input products hoisted, several cells in one scan) gives the
    OptimizedLSTMCell's numbers step by step, restarts included."""
    import flax.linen as nn

    cell = nn.OptimizedLSTMCell(H)
    rng = np.random.default_rng(3)
    T, B, F = 5, 3, 6
    xs = jnp.asarray(rng.normal(size=(T, B, F)), jnp.float32)
    resets = jnp.asarray(rng.random((T, B)) < 0.3)
    carry = (jnp.asarray(rng.normal(size=(B, H)), jnp.float32), jnp.asarray(rng.normal(size=(B, H)), jnp.float32))
    p1 = cell.init(jax.random.key(1), carry, xs[0])["params"]
    p2 = cell.init(jax.random.key(2), carry, xs[0])["params"]
    stepped = lambda p, c, x=xs: _stepped_on(cell, p, c, x, resets)
    # the hand-written gradient is autodiff's through the stepped cell (weights, inputs, carry)
    loss = lambda f: lambda p, c, x: jnp.sum(jnp.sin(f(p, c, x)[1])) + jnp.sum(f(p, c, x)[0][0] ** 2)

    @jax.jit                                 # one compile: faster than the ops one by one
    def compared(p1, p2):
        return dict(
            want=stepped(p1, carry), got=nets.lstm_sequence(p1, carry, xs, resets),
            g_want=jax.grad(loss(lambda p, c, x: stepped(p, c)), argnums=(0, 1))(p1, carry, xs),
            g_got=jax.grad(loss(lambda p, c, x: nets.lstm_sequence(p, c, x, resets)), argnums=(0, 1))(p1, carry, xs),
            g_x=jax.grad(lambda x: jnp.sum(jnp.sin(nets.lstm_sequence(p1, carry, x, resets)[1])))(xs),
            g_x_want=jax.grad(lambda x: jnp.sum(jnp.sin(stepped(p1, carry, x)[1])))(xs),
            two=nets.lstm_sequence((p1, p2), (carry, carry), (xs, xs), resets), want2=stepped(p2, carry)[1])

    out = compared(p1, p2)
    (want_c, want_h), (got_c, got_h) = out["want"], out["got"]
    np.testing.assert_allclose(got_h, want_h, rtol=1e-5, atol=1e-6)
    for a, b in zip(got_c, want_c):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree.leaves(out["g_got"]), jax.tree.leaves(out["g_want"])):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(out["g_x"], out["g_x_want"], rtol=1e-4, atol=1e-5)
    (c1, c2), (h1, h2) = out["two"]
    np.testing.assert_allclose(h1, want_h, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(h2, out["want2"], rtol=1e-5, atol=1e-6)


def _stepped_on(cell, p, c, xs, resets):
    """The cell called step by step over ``xs [T, B, F]`` with restarts: (carry, hs [T, B, H])."""
    hs = []
    for t in range(xs.shape[0]):
        c = jax.tree.map(lambda v: jnp.where(resets[t][:, None], 0.0, v), c)
        c, h = cell.apply({"params": p}, c, xs[t])
        hs.append(h)
    return c, jnp.stack(hs)


@pytest.mark.parametrize("which", ["policy", "att_policy"])
def test_policy_sequence_is_the_policy_stepped(which, request, scene):
    """Policy.inputs on every step, then Policy.sequence over [T, B] equals T calls of the policy
    (episode starts restart the carries), for both inputs."""
    pol, params, apply = request.getfixturevalue(which)
    rng = np.random.default_rng(4)
    T, B = 6, 2
    obs = np.repeat(np.asarray(scene)[None, None], T * B, 0).reshape(T, B, *scene.shape).copy()
    obs[..., :4] += rng.normal(0, 2.0, obs[..., :4].shape) * (obs[..., 6:7] > 0)
    obs = jnp.asarray(obs)
    starts = jnp.asarray(rng.random((T, B)) < 0.3)
    busy = jax.tree.map(lambda x: jnp.broadcast_to(x + 0.3, (B,) + x.shape), pol.initial_carry())
    step = jax.vmap(lambda c, o, r: apply(params, c, o, r))
    c, logits, values = busy, [], []
    for t in range(T):
        c, l, v = step(c, obs[t], starts[t])
        logits.append(l)
        values.append(v)
    x = jax.vmap(jax.vmap(lambda o: pol.apply(params, o, method=nets.Policy.inputs)))(obs)
    c_seq, l_seq, v_seq = pol.apply(params, busy, x, starts, method=nets.Policy.sequence)
    assert l_seq.shape == (T, B, nets.NUM_ACTIONS) and v_seq.shape == (T, B)
    np.testing.assert_allclose(l_seq, jnp.stack(logits), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v_seq, jnp.stack(values), rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree.leaves(c_seq), jax.tree.leaves(c)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("which", ["policy", "att_policy"])
def test_a_privileged_critic_reads_its_states_and_the_actor_does_not(which, request, scene):
    """critic_internal_state goes into the critic's rows alone: the actor's input and logits are
    those without it, the critic's input that of a policy told those states."""
    pol, params, apply = request.getfixturevalue(which)
    states = jnp.tile(jnp.array([[0.0, 1.0, 1.0, 0.0]]), (3, 1))       # vehicle slots 1..3
    inputs = lambda *a, **k: pol.apply(params, scene, *a, method=nets.Policy.inputs, **k)
    blind, told, privileged = inputs(), inputs(states), inputs(critic_internal_state=states)
    np.testing.assert_array_equal(privileged["actor"], blind["actor"])
    np.testing.assert_array_equal(privileged["critic"], told["critic"])
    assert not np.allclose(told["critic"], blind["critic"])
    _, logits, value = apply(params, pol.initial_carry(), scene, jnp.bool_(True))
    _, logits_p, value_p = apply(params, pol.initial_carry(), scene, jnp.bool_(True), critic_internal_state=states)
    np.testing.assert_array_equal(logits_p, logits)
    assert value_p != value


def test_time_tiled_gives_the_untiled_values_and_gradients():
    rng = np.random.default_rng(5)
    xs = jnp.asarray(rng.normal(size=(12, 3, 4)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(4, 5)), jnp.float32)
    fn = lambda w, x, none: {"y": jnp.tanh(x @ w), "s": jnp.sum(x, -1)}
    want = fn(w, xs, None)
    for tile in (4, 3, 5, 0, 12):          # 5 does not divide 12 and 0 is off: one call
        got = nets.time_tiled(lambda x, n: fn(w, x, n), (xs, None), tile)
        np.testing.assert_allclose(got["y"], want["y"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got["s"], want["s"], rtol=1e-5, atol=1e-6)
    loss = lambda w, tile: jnp.sum(jnp.sin(nets.time_tiled(lambda x: fn(w, x, None)["y"], (xs,), tile)))
    np.testing.assert_allclose(jax.grad(loss)(w, 4), jax.grad(loss)(w, 0), rtol=1e-5, atol=1e-6)
