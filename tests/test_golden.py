"""Pinned numbers: a fixed-key smoke run and its evaluation compute what they computed before.

Refactors that must not change what the code computes are checked against
``tests/golden/smoke.json`` (regenerate with ``python tests/golden/make_golden.py`` only for a
change meant to change the numbers, and say so in its commit). On the machine that wrote the
file the match is bitwise (``make_golden.py --check`` compares the SHA-256 of the parameters);
here floats are compared to a tolerance so that another CPU's instruction choices do not fail
the test: 1e-6 relative for the evaluation, 1e-3 relative (1e-5 absolute) for the training
metrics and the parameters, whose rounding differences grow over the run's updates (an AVX2
machine differs from the AVX-512 one that wrote the file by up to 6.8e-5 relative on a parameter
and 3.7e-6 on a metric, measured; a change of what the code computes moves them by far more).
"""

import json
import math

import pytest

from tests.golden.make_golden import GOLDEN, compute

pytestmark = pytest.mark.slow
TRAINED = (1e-3, 1e-5)      # (relative, absolute) tolerance for what training updates computed


@pytest.fixture(scope="module")
def pinned(tmp_path_factory):
    with open(GOLDEN) as f:
        want = json.load(f)
    return want, compute(str(tmp_path_factory.mktemp("golden")))


def _close(a, b, path="", rel=1e-6, abs_=1e-7):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}", rel, abs_)
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]", rel, abs_)
    elif isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            assert a == b, path
        elif math.isnan(a) or math.isnan(b):
            assert math.isnan(a) and math.isnan(b), path
        else:
            assert math.isclose(a, b, rel_tol=rel, abs_tol=abs_), f"{path}: {a} != {b}"
    else:
        assert a == b, path


def test_training_metrics_are_pinned(pinned):
    want, got = pinned
    _close(got["metrics"], want["metrics"], "metrics", *TRAINED)


def test_parameters_are_pinned(pinned):
    want, got = pinned
    _close(got["params"], want["params"], "params", *TRAINED)
    _close(got["cf_params_sum"], want["cf_params_sum"], "cf_params_sum", *TRAINED)


def test_evaluation_is_pinned(pinned):
    want, got = pinned
    _close(got["evaluation"], want["evaluation"], "evaluation")
