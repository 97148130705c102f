"""The simulator's counter-based random numbers: ranges, moments, independence, extremes."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.sim import rng


def test_uniform_and_normal_moments():
    key = jax.random.PRNGKey(3)
    u = np.asarray(rng.uniform(key, (200_000,), 1))
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 3e-3 and abs(u.var() - 1 / 12) < 2e-3
    z = np.asarray(rng.normal(key, (200_000,), 2))
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert abs((np.abs(z) > 1.96).mean() - 0.05) < 0.003


def test_streams_and_keys_are_independent():
    k1, k2 = jax.random.PRNGKey(0), jax.random.PRNGKey(1)
    a = np.asarray(rng.uniform(k1, (50_000,), 1))
    b = np.asarray(rng.uniform(k1, (50_000,), 2))
    c = np.asarray(rng.uniform(k2, (50_000,), 1))
    for x, y in ((a, b), (a, c), (a[:-1], a[1:])):
        assert abs(np.corrcoef(x, y)[0, 1]) < 0.02
    np.testing.assert_array_equal(a, np.asarray(rng.uniform(k1, (50_000,), 1)))    # deterministic
    typed = rng.uniform(jax.random.key(0), (4,), 1)                                 # typed keys work
    assert typed.shape == (4,)


def test_normal_is_finite_at_the_extreme_words():
    b = jnp.array([0, 1, 2 ** 31, 2 ** 32 - 2, 2 ** 32 - 1], jnp.uint32)
    z = np.asarray(rng.normal_from_bits(b))
    assert np.isfinite(z).all() and z.max() > 3.5 and z.min() < -3.5 and abs(z[2]) < 1e-5
