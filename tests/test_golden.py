"""Pinned numbers: a fixed-key smoke run and its evaluation compute what they computed before.

Refactors that must not change what the code computes are checked against
``tests/golden/smoke.json`` (regenerate with ``python tests/golden/make_golden.py`` only for a
change meant to change the numbers, and say so in its commit). On the machine that wrote the
file the match is bitwise (``make_golden.py --check`` compares the SHA-256 of the parameters);
here floats are compared to 1e-6 relative so that another CPU's instruction choices do not fail
the test.
"""

import json
import math

import pytest

from tests.golden.make_golden import GOLDEN, compute

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pinned(tmp_path_factory):
    with open(GOLDEN) as f:
        want = json.load(f)
    return want, compute(str(tmp_path_factory.mktemp("golden")))


def _close(a, b, path=""):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            assert a == b, path
        elif math.isnan(a) or math.isnan(b):
            assert math.isnan(a) and math.isnan(b), path
        else:
            assert math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-7), f"{path}: {a} != {b}"
    else:
        assert a == b, path


def test_training_metrics_are_pinned(pinned):
    want, got = pinned
    _close(got["metrics"], want["metrics"], "metrics")


def test_parameters_are_pinned(pinned):
    want, got = pinned
    _close(got["params"], want["params"], "params")
    _close(got["cf_params_sum"], want["cf_params_sum"], "cf_params_sum")


def test_evaluation_is_pinned(pinned):
    want, got = pinned
    _close(got["evaluation"], want["evaluation"], "evaluation")
