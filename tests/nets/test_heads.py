"""Heads, interactivity (eq. 14), trajectory loss (eq. 15) and an end-to-end gradient step."""


import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxnav import nets
from tests.nets.helpers import make_obs as _make_obs

H = 8


def make_obs(seed=0, steps=3, num_veh=3, num_ped=2, absent=()):
    return _make_obs(seed, steps, absent, num_veh, num_ped)


def zeros_like_params(module, *args):
    shapes = jax.eval_shape(module.init, jax.random.key(0), *args)
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


# ----------------------------------------------------------------------------- eq. 14
def test_interactivity_hand_computed():
    mu_w = jnp.array([[[0.0, 0.0], [1.0, 1.0]], [[2.0, 0.0], [3.0, 0.0]]])  # [A=2, T=2, 2]
    mu_wo = jnp.array([[[0.0, 1.0], [1.0, 3.0]], [[2.0, 0.0], [3.0, 0.0]]])
    w = nets.interactivity(mu_w, mu_wo)
    np.testing.assert_allclose(w, [1.0 + 4.0, 0.0])
    np.testing.assert_allclose(nets.interactivity(mu_w, mu_wo, mask=jnp.array([False, True])),
                               [0.0, 0.0])
    batched = nets.interactivity(jnp.stack([mu_w, mu_wo]), jnp.stack([mu_wo, mu_wo]))
    np.testing.assert_allclose(batched, [[5.0, 0.0], [0.0, 0.0]])


# ----------------------------------------------------------------------------- eq. 15
@pytest.fixture(scope="module")
def loss_case():
    # 3 agents, horizon 2; agent 2 has no valid target step
    mu = jnp.array([[[1.0, 0.0], [2.0, 0.0]],
                    [[0.0, 0.0], [0.0, 0.0]],
                    [[5.0, 5.0], [5.0, 5.0]]])
    target = jnp.array([[[0.0, 0.0], [0.0, 0.0]],
                        [[0.0, 3.0], [np.nan, np.nan]],  # invalid step holds garbage
                        [[0.0, 0.0], [0.0, 0.0]]])
    mask = jnp.array([[True, True], [True, False], [False, False]])
    return mu, target, mask


def test_trajectory_loss_equal_weights(loss_case):
    mu, target, mask = loss_case
    # agent 0: 1 + 4 = 5, agent 1: 9 (second step invalid), agent 2 not counted
    np.testing.assert_allclose(nets.trajectory_loss(mu, target, mask), (5.0 + 9.0) / 2)


def test_trajectory_loss_weighted(loss_case):
    mu, target, mask = loss_case
    w = jnp.array([2.0, 0.5, 100.0])
    np.testing.assert_allclose(nets.trajectory_loss(mu, target, mask, w),
                               (2.0 * 5.0 + 0.5 * 9.0) / 2)
    # weights are stop_gradient-ed; gradients stay finite despite NaN at invalid steps
    g_w = jax.grad(lambda w: nets.trajectory_loss(mu, target, mask, w))(w)
    np.testing.assert_array_equal(g_w, 0.0)
    g_mu = jax.grad(lambda m: nets.trajectory_loss(m, target, mask, w))(mu)
    assert np.all(np.isfinite(g_mu))
    np.testing.assert_allclose(g_mu[0], 2.0 * 2.0 * (mu[0] - target[0]) / 2)
    np.testing.assert_array_equal(g_mu[2], 0.0)


def test_trajectory_loss_batched_and_empty(loss_case):
    mu, target, mask = loss_case
    both = nets.trajectory_loss(jnp.stack([mu, mu]), jnp.stack([target, target]),
                                jnp.stack([mask, mask]))
    np.testing.assert_allclose(both, (2 * 5.0 + 2 * 9.0) / 4)  # pooled over the batch
    assert float(nets.trajectory_loss(mu, target, jnp.zeros_like(mask))) == 0.0


# ----------------------------------------------------------------------------- heads
def test_internal_state_head_shapes():
    head = nets.InternalStateHead(hidden=H)
    emb = jnp.ones((3, 2 * H))
    params = zeros_like_params(head, emb)
    assert set(params["params"]["mlp"]) == {"dense_0", "dense_1", "dense_2"}  # 3 layers
    trait, intention = head.apply(params, emb)
    assert trait.shape == intention.shape == (3, 2)
    trait_b, _ = jax.vmap(lambda e: head.apply(params, e))(jnp.ones((4, 3, 2 * H)))
    assert trait_b.shape == (4, 3, 2)


def test_trajectory_head_is_offset_from_current_position():
    obs = jnp.asarray(make_obs(absent=(2,))[0])
    emb = jnp.ones((obs.shape[0], 2 * H))
    head = nets.TrajectoryHead(hidden=H)
    assert head.horizon == nets.DEFAULT_HORIZON == 10
    params = zeros_like_params(head, emb, obs)
    mu = head.apply(params, emb, obs)
    assert mu.shape == (obs.shape[0], 10, 2)
    present = np.asarray(obs[:, 6]) > 0
    # zero MLP -> zero offset: every future position is the current one
    np.testing.assert_allclose(np.asarray(mu)[present],
                               np.repeat(np.asarray(obs)[present, None, :2], 10, axis=1))
    assert np.all(np.asarray(mu)[2] == 0.0)  # empty slot
    bias = params["params"]["mlp"]["dense_2"]["bias"]
    params["params"]["mlp"]["dense_2"]["bias"] = bias.at[0].set(0.3)  # step 1, x
    mu2 = head.apply(params, emb, obs)
    np.testing.assert_allclose(mu2[present, 0, 0] - mu[present, 0, 0],
                               0.3 * nets.TRAJ_OFFSET_SCALE, rtol=1e-5)


# ----------------------------------------------------------------------------- training
def test_gradient_step_lowers_loss():
    """Encoder + TP head + ISI head trained jointly with adam: loss goes down."""
    obs = jnp.asarray(make_obs(seed=3, steps=4, absent=(5,)))
    num = obs.shape[1]
    horizon = 3
    rng = np.random.default_rng(0)
    target = jnp.asarray(obs[..., None, :2] + rng.normal(0, 2.0, (4, num, horizon, 2)),
                         jnp.float32)
    mask = jnp.broadcast_to(obs[..., 6:7] > 0, (4, num, horizon))
    trait = jnp.array([0, 1, 1])

    enc = nets.Encoder(kind="st_gat", hidden=H)
    tp = nets.TrajectoryHead(horizon=horizon, hidden=H)
    isi = nets.InternalStateHead(hidden=H)
    carry0 = enc.initial_carry(num)
    reset = jnp.zeros((4, num), bool).at[0].set(True)

    def init(key):
        k1, k2, k3 = jax.random.split(key, 3)
        p_enc = enc.init(k1, carry0, obs[0], reset[0])
        emb = jnp.zeros((num, 2 * H))
        return {"enc": p_enc, "tp": tp.init(k2, emb, obs[0]), "isi": isi.init(k3, emb[1:4])}

    def loss_fn(params):
        def body(c, xs):
            o, r = xs
            c, emb = enc.apply(params["enc"], c, o, r)
            mu = tp.apply(params["tp"], emb, o)
            logits, _ = isi.apply(params["isi"], emb[1:4])
            return c, (mu, logits)

        _, (mu, logits) = jax.lax.scan(body, carry0, (obs, reset))
        ce = optax.softmax_cross_entropy_with_integer_labels(
            logits, jnp.broadcast_to(trait, logits.shape[:-1])).mean()
        return nets.trajectory_loss(mu, target, mask) + ce

    params = jax.jit(init)(jax.random.key(0))
    opt = optax.adam(1e-2)

    @jax.jit
    def train(params):
        def step(carry, _):
            p, s = carry
            loss, g = jax.value_and_grad(loss_fn)(p)
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), loss

        (p, _), losses = jax.lax.scan(step, (params, opt.init(params)), None, length=40)
        return p, losses

    new_params, losses = train(params)
    losses = np.asarray(losses)
    assert np.all(np.isfinite(losses))
    assert losses[-1] < 0.8 * losses[0]
    changed = jax.tree.map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))),
                           params, new_params)
    assert all(jax.tree.leaves(changed))
