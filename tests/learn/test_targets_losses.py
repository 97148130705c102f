"""GAE, future-trajectory targets and losses against hand-computed values."""

import jax.numpy as jnp
import numpy as np

from jaxnav import nets
from jaxnav.learn import losses, targets


def test_gae_hand_computed():
    r = jnp.array([[1.0], [0.0], [2.0]])
    v = jnp.array([[0.5], [0.4], [0.3]])
    d = jnp.array([[False], [True], [False]])
    last = jnp.array([0.2])
    g, lam = 0.9, 0.8
    # t=2: delta = 2 + 0.9*0.2 - 0.3 = 1.88; A2 = 1.88
    # t=1: episode ends -> delta = 0 - 0.4 = -0.4; A1 = -0.4
    # t=0: delta = 1 + 0.9*0.4 - 0.5 = 0.86; A0 = 0.86 + 0.9*0.8*(-0.4) = 0.572
    adv, ret = targets.gae(r, v, d, last, g, lam)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [0.572, -0.4, 1.88], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret[:, 0]), [1.072, 0.0, 2.18], rtol=1e-6)


def test_gae_bootstraps_truncation_and_takes_per_step_discounts():
    """A time-limit end bootstraps r + g V(final); a termination does not; each step may have
    its own discount (a decision of n simulator steps discounts by g_step ** n)."""
    r = jnp.array([[1.0, 1.0], [0.5, 0.5], [2.0, 2.0]])
    v = jnp.array([[0.5, 0.5], [0.4, 0.4], [0.3, 0.3]])
    d = jnp.array([[False, False], [True, True], [False, False]])
    final = jnp.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]])   # env 0 truncated at t=1, env 1 terminated
    last = jnp.array([0.2, 0.2])
    g = jnp.array([[0.9, 0.9], [0.81, 0.81], [0.9, 0.9]])    # t=1 took two simulator steps
    lam = 0.8
    # env 0: t=2: 2 + 0.9*0.2 - 0.3 = 1.88; t=1: 0.5 + 0.81*3 - 0.4 = 2.53 (no trace past the end);
    #        t=0: delta = 1 + 0.9*0.4 - 0.5 = 0.86, A0 = 0.86 + 0.9*0.8*2.53 = 2.6816
    # env 1: t=1: 0.5 - 0.4 = 0.1; t=0: 0.86 + 0.72*0.1 = 0.932
    adv, ret = targets.gae(r, v, d, last, g, lam, final_values=final)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [2.6816, 2.53, 1.88], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(adv[:, 1]), [0.932, 0.1, 1.88], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), np.asarray(adv + v), rtol=1e-6)


def test_future_trajectory_targets_and_masks():
    # T=6 steps, B=1, A=3 slots, horizon 2. Slot 1 is replaced by a new agent at t=3; the
    # episode ends with the transition at t=4 (obs 5 is a fresh episode); slot 2 is absent at t=2.
    T, A, H = 6, 3, 2
    pos = np.zeros((T, 1, A, 2), np.float32)
    for t in range(T):
        pos[t, 0, :, 0] = t + 10 * np.arange(A)
    present = np.ones((T, 1, A), bool)
    present[2, 0, 2] = False
    new = np.zeros((T, 1, A), bool)
    new[3, 0, 1] = True
    done = np.zeros((T, 1), bool)
    done[4, 0] = True
    tgt, mask = targets.future_trajectories(jnp.asarray(pos), jnp.asarray(present), jnp.asarray(new),
                                            jnp.asarray(done), H)
    tgt, mask = np.asarray(tgt), np.asarray(mask)
    assert tgt.shape == (T, 1, A, H, 2) and mask.shape == (T, 1, A, H)
    np.testing.assert_array_equal(tgt[1, 0, 0, :, 0], [2.0, 3.0])
    expect = np.ones((T, A, H), bool)
    expect[T - 1] = False; expect[T - 2, :, 1] = False          # beyond the rollout
    expect[4] = False; expect[3, :, 1] = False                  # across the episode end after t=4
    expect[2, 1] = False; expect[1, 1, 1] = False               # slot 1 changes agent at t=3
    expect[2, 2] = False; expect[1, 2] = False; expect[0, 2, 1] = False   # slot 2 absent at t=2
    np.testing.assert_array_equal(mask[:, 0], expect)


def test_interactivity_and_trajectory_losses_hand_computed():
    mu_w = jnp.array([[[0.0, 0.0], [1.0, 1.0]], [[2.0, 0.0], [2.0, 0.0]]])     # [A=2, T_f=2, 2]
    mu_wo = jnp.array([[[0.0, 1.0], [1.0, 3.0]], [[2.0, 0.0], [2.0, 0.0]]])
    w = nets.interactivity(mu_w, mu_wo)
    np.testing.assert_allclose(np.asarray(w), [1.0 + 4.0, 0.0])
    target = jnp.array([[[1.0, 0.0], [1.0, 1.0]], [[2.0, 1.0], [0.0, 0.0]]])
    mask = jnp.array([[True, True], [True, False]])
    # errors: agent 0: 1 + 0 = 1; agent 1 (only step 0 valid): 1
    np.testing.assert_allclose(float(nets.trajectory_loss(mu_w, target, mask)), (1.0 + 1.0) / 2)
    np.testing.assert_allclose(float(nets.trajectory_loss(mu_w, target, mask, jnp.array([3.0, 0.5]))),
                               (3.0 * 1.0 + 0.5 * 1.0) / 2)


def test_ppo_actor_loss_hand_computed():
    logits = jnp.log(jnp.array([[0.5, 0.25, 0.25], [0.2, 0.6, 0.2]]))
    actions = jnp.array([0, 1])
    old_logp = jnp.log(jnp.array([0.4, 0.6]))
    adv = jnp.array([1.0, -1.0])
    loss, info = losses.ppo_actor_loss(logits, actions, old_logp, adv, clip_eps=0.2, ent_coef=0.0, normalise=False)
    # ratio 1.25 (clipped to 1.2 for A>0) and 1.0: surrogate = mean(min(1.25, 1.2), -1) = 0.1
    np.testing.assert_allclose(float(loss), -0.1, rtol=1e-5)
    np.testing.assert_allclose(float(info["clip_frac"]), 0.5)
    ent = -(0.5 * np.log(0.5) + 2 * 0.25 * np.log(0.25) + 2 * 0.2 * np.log(0.2) + 0.6 * np.log(0.6)) / 2
    np.testing.assert_allclose(float(info["entropy"]), ent, rtol=1e-5)
    v = losses.ppo_value_loss(jnp.array([1.0, 0.0]), jnp.array([0.5, 0.0]), jnp.array([2.0, 1.0]), 0.2)
    # V clipped to 0.7 for the first: max((1-2)^2, (0.7-2)^2) = 1.69; second: 1 -> 0.5 * mean
    np.testing.assert_allclose(float(v), 0.5 * (1.69 + 1.0) / 2, rtol=1e-5)


def test_a2c_and_isi_losses_hand_computed():
    logits = jnp.log(jnp.array([[0.5, 0.25, 0.25]]))
    l, _ = losses.a2c_actor_loss(logits, jnp.array([1]), jnp.array([2.0]), ent_coef=0.0)
    np.testing.assert_allclose(float(l), -np.log(0.25) * 2.0, rtol=1e-6)
    tl = jnp.log(jnp.array([[0.8, 0.2], [0.3, 0.7], [0.5, 0.5]]))
    il = jnp.log(jnp.array([[0.9, 0.1], [0.4, 0.6], [0.5, 0.5]]))
    loss, info = losses.isi_loss(tl, il, jnp.array([0, 0, 1]), jnp.array([0, 1, 1]), jnp.array([True, True, False]))
    expect = (-np.log(0.8) - np.log(0.3)) / 2 + (-np.log(0.9) - np.log(0.6)) / 2
    np.testing.assert_allclose(float(loss), expect, rtol=1e-5)
    np.testing.assert_allclose(float(info["trait_acc"]), 0.5)
    np.testing.assert_allclose(float(info["intention_acc"]), 1.0)
    # float weights: weighted means (the identifiability run's far_weight)
    loss, info = losses.isi_loss(tl, il, jnp.array([0, 0, 1]), jnp.array([0, 1, 1]), jnp.array([1.0, 0.25, 0.0]))
    expect = (-np.log(0.8) - 0.25 * np.log(0.3)) / 1.25 + (-np.log(0.9) - 0.25 * np.log(0.6)) / 1.25
    np.testing.assert_allclose(float(loss), expect, rtol=1e-5)
    np.testing.assert_allclose(float(info["trait_acc"]), 1.0 / 1.25, rtol=1e-6)
