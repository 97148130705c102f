"""Suite-wide settings: the suite's XLA programs compile at LLVM optimisation level 0 with XLA's
CPU elemental emitters instead of its fusion emitters.

The suite is bound by XLA compiles (most tests compile a tiny program once and run it a few
steps). LLVM's optimisation passes and the fusion emitters are most of a CPU compile: with both
settings a tiny training update compiles in less than half the time level 0 alone takes, while
tests that run long simulations run about as fast as before (``docs/performance.md#tests``,
measured). What the programs compute is the same up to float rounding (the golden numbers'
tolerance covers it). Set either flag in ``XLA_FLAGS`` yourself to test with another setting;
checks started in fresh processes (``tests/learn/procs.py``) inherit both.
"""

import os
import shutil
import tempfile

import pytest

# the suite's XLA flags and their values (each applied unless XLA_FLAGS already sets it)
SUITE_XLA_FLAGS = {"--xla_backend_optimization_level": "0", "--xla_cpu_use_fusion_emitters": "false"}

# before any test initialises a JAX backend (XLA reads the flags then, not at import)
for _flag, _value in SUITE_XLA_FLAGS.items():
    if _flag not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}={_value}".strip()

# One persistent compilation cache per run of the suite, shared by the xdist workers and the
# checks they start in fresh processes (they inherit the variable): a program that one of them
# compiled (the tiny full method's chunk, its pre-trainer, a scripted policy's evaluation) the
# others read from disk instead of compiling it again. The process that made the directory
# removes it when the run ends; a JAX_COMPILATION_CACHE_DIR you set is used as it is, and kept.
_OWN_JIT_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_JIT_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxnav-suite-jit-cache-")


def pytest_unconfigure(config):
    if _OWN_JIT_CACHE:
        shutil.rmtree(_OWN_JIT_CACHE, ignore_errors=True)


# Longest files first. xdist's `--dist loadfile` hands each worker whole files from a queue in
# collection order (`--no-loadscope-reorder`, pyproject.toml; its default orders files by their
# number of tests), so starting the long ones first keeps both workers busy to the end (longest
# processing time first) instead of leaving one idle while the other runs a long file it took
# late. Seconds on one worker, as measured (`docs/performance.md#tests`); a file not named here
# keeps its place after these, and a stale figure costs only balance, never a result.
FILE_SECONDS = {
    "tests/learn/test_trainer.py": 135, "tests/test_policies.py": 122, "tests/learn/test_variants.py": 102,
    "tests/test_evaluate.py": 79, "tests/learn/test_distribute.py": 71, "tests/learn/test_multihost.py": 59,
    "tests/learn/test_distill.py": 54, "tests/test_notebook.py": 53, "tests/test_study.py": 38,
    "tests/test_golden.py": 28, "tests/test_belief.py": 27, "tests/nets/test_encoder.py": 26,
    "tests/learn/test_identify.py": 24, "tests/learn/test_run_cli.py": 24, "tests/nets/test_policy.py": 23,
    "tests/learn/test_sweep.py": 20, "tests/sim/test_driver.py": 17, "tests/nets/test_graph.py": 15,
    "tests/learn/test_checkpoint.py": 11, "tests/sim/test_env.py": 11, "tests/learn/test_config.py": 8,
    "tests/sim/test_interactions.py": 7, "tests/sim/test_world.py": 7, "tests/learn/test_pretrain.py": 7,
    "tests/nets/test_heads.py": 6, "tests/sim/test_gymnax_bridge.py": 5, "tests/learn/test_loggers.py": 4,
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
