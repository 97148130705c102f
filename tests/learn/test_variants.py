"""Each method's wiring and one update of every distinct update structure: which networks
it builds, which states its policy reads, which parameters the policy loss reaches, and that
the other algorithm and encoders train. (Split from test_trainer.py so the two files compile on
two workers side by side.)"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.learn import rollout as R
from jaxnav.learn.pretrain import Pretrainer
from jaxnav.learn.run import get_trainer
from jaxnav.learn.variants import build_networks
from tests.learn.conftest import tiny

pytestmark = pytest.mark.slow   # compiles whole updates (see pyproject markers)

VARIANTS = {
    "none": dict(isi="none", tp="none", interactivity=False),
    "a": dict(isi="a", tp="none", interactivity=False),
    "b": dict(isi="b", tp="none", interactivity=False),
    "c": dict(isi="c", tp="none", interactivity=False),
    "d": dict(isi="d", tp="none", interactivity=False),
    "e": dict(isi="e", tp="none", interactivity=False),
    "gt": dict(isi="gt", tp="none", interactivity=False),
}


@pytest.fixture(scope="module")
def cf_params():
    cfg = tiny()
    return jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(5)).params


def _tree_equal(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_variant_wiring(variant):
    cfg = tiny(**VARIANTS[variant])
    tr = get_trainer(cfg)
    runner = jax.jit(tr.init)(jax.random.PRNGKey(2))
    assert (tr.networks.aux_encoder is not None) == (variant != "none" and variant != "gt")
    # optimisers: one for everything in (e); actor/critic/aux otherwise
    assert set(runner.opt_state) == ({"all"} if variant == "e" else
                                     {"actor", "critic"} | ({"aux"} if "aux" in runner.params else set()))

    env_out, traj = jax.jit(lambda r: R.rollout(cfg, tr.env, tr.networks, r.params, r.cf_params, tr.env_params,
                                               r.env, jax.random.PRNGKey(3)))(runner)
    present = np.asarray(traj.vehicle_present)
    st = np.asarray(traj.states_in)
    gt = np.concatenate([np.eye(2)[np.asarray(traj.trait)], np.eye(2)[np.asarray(traj.intention)]], -1)
    source = cfg.spec.states("train")
    if source == "gt":
        np.testing.assert_allclose(st[present], gt[present])
    elif source == "inferred":
        assert not np.allclose(st[present], gt[present])
        np.testing.assert_allclose(st[..., :2].sum(-1)[present], 1.0, rtol=1e-5)   # probabilities
    else:
        assert (st == 0).all()

    # which parameters the policy-optimisation loss reaches
    tgt_shape = traj.obs.shape[:3] + (cfg.auxiliary.horizon, 2)
    grads, _ = jax.jit(jax.grad(tr._ppo_loss, has_aux=True))(       # one compile: ~3 s less than eager
        runner.params, runner.env["carry"], traj, jnp.ones(traj.reward.shape), jnp.zeros(traj.reward.shape),
        jnp.zeros(tgt_shape), jnp.zeros(tgt_shape[:-1], bool), cfg.ppo.ent_coef)
    norms = {g: float(optax_global_norm(grads[g])) for g in grads}
    assert norms["actor"] > 0 and norms["critic"] >= 0
    if "aux" in grads:
        if cfg.spec.shared_encoder:
            assert norms["aux"] > 0, "shared encoder: the policy loss must reach it"
        else:
            assert norms["aux"] == 0, "separate encoder: the policy loss must not reach it"

    # the whole update (a compile of ~30 s each): for every distinct update structure — no aux
    # (none; gt differs from it only in the states the rollout feeds, checked above), separate
    # encoder (a; c differs from it only in the states the rollout feeds, checked above), shared
    # (d), joint optimiser (e; b is e with two optimisers, whose grouping is checked above). The
    # default full method's update is in test_trainer.py.
    if variant in ("b", "c", "gt"):
        return
    new_runner, metrics = tr.update_fn()(runner)
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())
    if variant == "a":
        # the supervised update moved the encoder; the policy loss did not contribute to it
        assert not _tree_equal(runner.params["aux"], new_runner.params["aux"])


def optax_global_norm(tree):
    import optax

    return optax.tree.norm(tree)


# the other encoders train inside the smallest method that has a graph encoder (ISI(a): the ISI
# head's encoder); the full method's extra parts are encoder-independent and trained above
@pytest.mark.parametrize("over", [dict(algo="a2c", isi="none", tp="none", interactivity=False),
                                  dict(encoder="lstm", isi="a", tp="equal", interactivity=False),
                                  dict(encoder="st_gcn", isi="a", tp="none", interactivity=False),
                                  dict(encoder="st_sage", isi="a", tp="none", interactivity=False)])
def test_other_algorithms_and_encoders_update(over, cf_params):
    cfg = tiny(**over)
    tr = get_trainer(cfg)
    cf = cf_params if cfg.spec.counterfactual and cfg.encoder.kind == "st_gat" else None
    if cfg.spec.counterfactual and cf is None:
        cf = jax.jit(Pretrainer(cfg).init)(jax.random.PRNGKey(5)).params
    runner = jax.jit(lambda k: tr.init(k, cf))(jax.random.PRNGKey(4))
    new_runner, metrics = tr.update_fn()(runner)
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())
    assert not _tree_equal(runner.params["actor"], new_runner.params["actor"])


def test_policy_context_appends_the_episode_clock():
    """``policy.time_input`` appends elapsed steps / the 25 s limit to the LSTM's extra input,
    after a shared encoder's embedding; without it the context passes through unchanged."""
    aware, plain = tiny(time_input=True), tiny()
    emb = jnp.arange(6.0).reshape(2, 3)
    np.testing.assert_allclose(np.asarray(R.policy_context(aware, None, jnp.array([0, 125]))), [[0.0], [0.5]])
    np.testing.assert_allclose(np.asarray(R.policy_context(aware, emb, jnp.array([250, 25]))),
                               [[0, 1, 2, 1.0], [3, 4, 5, 0.1]], rtol=1e-6)
    assert R.policy_context(plain, emb, jnp.array([3, 4])) is emb
    assert R.policy_context(plain, None, 7) is None
    assert "clock" in R.initial_carry(aware, build_networks(aware), 7) and "clock" not in R.initial_carry(plain, build_networks(plain), 7)
    assert aware.label.endswith("(time-aware)")
