"""One process of a multi-process training run over loopback (``tests/learn/test_distribute.py``
starts two of these, and a third with ``--single`` for the one-process reference).

    python -m tests.learn.multiprocess_check PROCESS_ID PORT RUN_DIR OUT_JSON [--single] [--updates U]

Each process trains the same tiny config with ``jaxnav.train`` (the environments split over the
two processes' devices) and writes its final parameters to ``OUT_JSON``.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np


def main(argv):
    pid, port, run_dir, out = int(argv[0]), int(argv[1]), argv[2], argv[3]
    single = "--single" in argv
    if not single:       # import jaxnav starts jax.distributed from these
        os.environ.update(JAXNAV_COORDINATOR=f"localhost:{port}", JAXNAV_NUM_PROCESSES="2",
                          JAXNAV_PROCESS_ID=str(pid))
    import jax

    import jaxnav  # noqa: F401

    from jaxnav.learn.run import get_trainer, train
    from tests.learn.conftest import tiny

    assert jax.process_count() == (1 if single else 2)
    updates = int(argv[argv.index("--updates") + 1]) if "--updates" in argv else 4
    cfg = tiny(name="mp", run_dir=run_dir, isi="none", tp="none", interactivity=False, num_envs=4,
               devices="all" if not single else "1", total_env_steps=4 * 8 * updates)
    result = train(cfg, quiet=True)
    leaves = [np.asarray(x).tolist() for x in jax.tree.leaves(result.params)]
    with open(out, "w") as f:
        json.dump({"process": jax.process_index(), "step": result.step, "params": leaves,
                   "mode": get_trainer(cfg).placement(cfg.run.num_seeds).mode}, f)


if __name__ == "__main__":
    main(sys.argv[1:])
