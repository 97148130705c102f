"""Suite-wide settings: the suite's XLA programs compile at LLVM optimisation level 0.

The suite is bound by XLA compiles (most tests compile a tiny program once and run it a few
steps), and LLVM's optimisation passes are most of a CPU compile. At level 0 a training-loop
test compiles about a third faster, while tests that run long simulations run about as fast
as before (``docs/performance.md``, measured). What the programs compute is the same up to
float rounding (the golden numbers' tolerance covers it). Set ``XLA_FLAGS`` yourself (any
``--xla_backend_optimization_level``) to test at another level; checks started in fresh
processes (``tests/learn/procs.py``) inherit the level.
"""

import os

import pytest

OPT_FLAG = "--xla_backend_optimization_level"
TEST_OPT_LEVEL = f"{OPT_FLAG}=0"
EMITTER_FLAG = "--xla_cpu_use_fusion_emitters"
TEST_EMITTERS = f"{EMITTER_FLAG}=false"

# before any test initialises a JAX backend (XLA reads the flags then, not at import)
if OPT_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + TEST_OPT_LEVEL).strip()
if EMITTER_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + TEST_EMITTERS).strip()

# Longest files first. xdist's `--dist loadfile` hands each worker whole files from a queue in
# collection order (`--no-loadscope-reorder`, pyproject.toml; its default orders files by their
# number of tests), so starting the long ones first keeps both workers busy to the end (longest
# processing time first) instead of leaving one idle while the other runs a long file it took
# late. Seconds on one worker, as measured (`docs/performance.md#tests`); a file not named here
# keeps its place after these, and a stale figure costs only balance, never a result.
FILE_SECONDS = {
    "tests/learn/test_trainer.py": 325, "tests/learn/test_variants.py": 260, "tests/learn/test_distribute.py": 175,
    "tests/test_policies.py": 165, "tests/test_evaluate.py": 140, "tests/test_notebook.py": 112,
    "tests/learn/test_multihost.py": 97, "tests/test_golden.py": 97, "tests/test_study.py": 75,
    "tests/learn/test_identify.py": 65, "tests/learn/test_run_cli.py": 41, "tests/test_belief.py": 39,
    "tests/learn/test_sweep.py": 38, "tests/nets/test_graph.py": 35, "tests/sim/test_driver.py": 33,
    "tests/nets/test_encoder.py": 25, "tests/nets/test_policy.py": 23, "tests/learn/test_pretrain.py": 22,
    "tests/sim/test_env.py": 22, "tests/nets/test_heads.py": 14, "tests/sim/test_interactions.py": 13,
}


def file_key(item) -> str:
    """``item``'s file relative to the repository root, with ``/`` (a ``FILE_SECONDS`` key)."""
    return os.path.relpath(str(item.path), str(item.config.rootpath)).replace(os.sep, "/")


def pytest_collection_modifyitems(session, config, items):
    """Order the collected tests file by file, longest files (``FILE_SECONDS``) first; a stable
    sort, so every file's tests keep their order (and their module-scoped fixtures). Tests of
    the research/ investigations (marker ``research``) are skipped unless the marker expression
    names them (``-m research``)."""
    items.sort(key=lambda item: -FILE_SECONDS.get(file_key(item), 0))
    if "research" not in (config.getoption("markexpr", "") or ""):
        skip = pytest.mark.skip(reason="a research/ investigation: run with -m research")
        for item in items:
            if "research" in item.keywords:
                item.add_marker(skip)
