"""The counterfactual predictor's error measures (jaxnav.learn.pretrain): the ADE by hand, and
the held-out ADE on fresh ego-less worlds behind research/counterfactual_fit.py."""

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from jaxnav.config import load_config
from jaxnav.learn import run as RUN
from jaxnav.learn.pretrain import displacement_error, pretrain_counterfactual
from tests.learn.conftest import TINY

pytestmark = pytest.mark.slow   # compiles a pre-training chunk and a held-out rollout

OVERRIDES = [f"{k}={v}" for k, v in TINY.items() if k != "run.name"] + ["run.name=cf_fit"]


def test_displacement_error_by_hand():
    mu = jnp.array([[[0.0, 0.0], [3.0, 4.0]], [[1.0, 1.0], [9.0, 9.0]]])          # [2, 2, 2]
    target = jnp.array([[[0.0, 0.0], [0.0, 0.0]], [[1.0, 2.0], [0.0, 0.0]]])
    mask = jnp.array([[True, True], [True, False]])
    # distances 0, 5, 1 (the masked 9-9 point does not count): mean 2
    np.testing.assert_allclose(float(displacement_error(mu, target, mask)), 2.0, rtol=1e-5)
    assert float(displacement_error(mu, target, jnp.zeros_like(mask))) == 0.0


@pytest.fixture(scope="module")
def fitted():
    cfg = load_config("configs/default.yaml", overrides=OVERRIDES)
    pt = RUN.get_pretrainer(cfg)
    params, hist = pretrain_counterfactual(cfg, jax.random.PRNGKey(0), pretrainer=pt)
    return cfg, pt, params, hist


def test_heldout_ade_is_deterministic_and_sees_the_world(fitted):
    cfg, pt, params, hist = fitted
    world, key = cfg.env_params(), jax.random.PRNGKey(3)
    ade, per_segment = pt.heldout_ade(params, world, key, 2)
    assert per_segment.shape == (2,) and np.all(np.isfinite(per_segment)) and np.all(per_segment > 0)
    assert float(per_segment.min()) - 1e-6 <= float(ade) <= float(per_segment.max()) + 1e-6
    again, _ = pt.heldout_ade(params, world, key, 2)
    assert float(again) == float(ade)
    # another p(Aggressive): other drivers, another error; another key: other scenarios
    assert float(pt.heldout_ade(params, world.replace(p_aggressive=1.0), key, 2)[0]) != float(ade)
    assert float(pt.heldout_ade(params, world, jax.random.PRNGKey(4), 2)[0]) != float(ade)


@pytest.mark.research
def test_counterfactual_fit_bench_prints_a_row_per_spread(fitted, capsys):
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(__file__), "..", "..", "research", "counterfactual_fit.py")
    spec = importlib.util.spec_from_file_location("counterfactual_fit", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--spread", "0", "--p-aggressive", "0.5", "0.9", "--segments", "2", "--key", "3",
                       *OVERRIDES]) == 0
    out = capsys.readouterr().out
    row = [line for line in out.splitlines() if line.strip().startswith("spread 0 ")]
    assert len(row) == 1, out
    figures = row[0].split()[-2:]
    cfg, pt, params, _ = fitted
    want = float(pt.heldout_ade(params, cfg.env_params(), jax.random.PRNGKey(3), 2)[0])
    assert figures[0] == f"{want:.3f}", (figures, want)      # the same pre-training (seed 0), the same key
    with pytest.raises(SystemExit):
        bench.main(["--p-aggressive", "1.5"])
