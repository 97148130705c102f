"""Regenerate ``tests/golden/smoke.json``: what a fixed-key smoke run and its evaluation compute.

    python tests/golden/make_golden.py [--check] [--out PATH]

The pinned numbers guard refactors that must not change what the code computes
(``tests/test_golden.py``). Regenerate only for a change that is *meant* to change the numbers,
and say so in the commit message. ``--check`` compares instead of writing and prints the SHA-256
of the parameters, so a bitwise comparison on one machine is one command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
GOLDEN = os.path.join(HERE, "smoke.json")
P_AGGRESSIVE = [0.5, 0.9]


EXTRA: dict = {}


def compute(run_dir: str) -> dict:
    """Train ``configs/smoke.yaml`` under ``run_dir`` and evaluate it; a JSON-able summary."""
    import jax

    import jaxnav

    cfg = jaxnav.load_config(os.path.join(ROOT, "configs", "smoke.yaml"), overrides={"run.run_dir": run_dir, **EXTRA})
    result = jaxnav.train(cfg, quiet=True)
    leaves = jax.tree_util.tree_flatten_with_path(result.params)[0]
    params = {}
    h = hashlib.sha256()
    for path, x in leaves:
        x = np.asarray(x)
        h.update(x.tobytes())
        params[jax.tree_util.keystr(path)] = [float(np.sum(x, dtype=np.float64)),
                                              float(np.sum(np.abs(x), dtype=np.float64))]
    cf = np.concatenate([np.asarray(x).ravel() for x in jax.tree.leaves(result.cf_params)])
    h.update(cf.tobytes())
    table = jaxnav.evaluate(result, episodes=cfg.run.eval_episodes, p_aggressive=P_AGGRESSIVE)
    evaluation = [{k: v for k, v in row.items() if k.endswith("_mean")} for row in table.to_dict()["rows"]]
    return {"metrics": result.metrics, "params": params, "cf_params_sum": float(cf.astype(np.float64).sum()),
            "evaluation": evaluation, "sha256": h.hexdigest()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--out", default=GOLDEN)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        got = compute(d)
    if args.check:
        with open(args.out) as f:
            want = json.load(f)
        same = got == want
        print(f"sha256 {got['sha256']} ({'bitwise equal' if got['sha256'] == want['sha256'] else 'DIFFERS'}); "
              f"summary {'identical' if same else 'differs'}")
        return 0 if same else 1
    with open(args.out, "w") as f:
        json.dump(got, f, indent=1, sort_keys=True)
    print(f"wrote {args.out} (sha256 {got['sha256']})")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    sys.exit(main())
