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

OPT_FLAG = "--xla_backend_optimization_level"
TEST_OPT_LEVEL = f"{OPT_FLAG}=0"

# before any test initialises a JAX backend (XLA reads the flags then, not at import)
if OPT_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + TEST_OPT_LEVEL).strip()
