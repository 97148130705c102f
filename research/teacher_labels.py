"""What a distillation teacher's labels are: how many of its decisions are critical, what it says
there, and whether it says the same twice. A diagnostic for the students of docs/distillation.md.

    python research/teacher_labels.py [--config configs/variants/distill_informed.yaml]
        [--batch 64] [--decisions 256] [--seed 3]

Drives ``--batch`` training worlds of the config for ``--decisions`` decisions with the config's
teacher (``distill.teacher``, deciding every ``policy.decision_interval`` steps) at the wheel,
and plans every decision twice with independent keys. Prints the decisions, goals and
collisions, the share of each of the planner's four cases (going and holding both safe in its
lookahead, going only, holding only, neither), the critical share
(:func:`jaxnav.learn.distill.critical`: exactly one safe), the labels on critical decisions,
and the teacher's agreement with its own second plan, overall and per case: the ceiling of a
student's agreement (1.0 for a deterministic planner). Teachers with a memory (the motion
filter) are refused: their second plan would need a second filter.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.learn import distill
from jaxnav.learn.rundir import get_trainer
from jaxnav.sim import driver


def labels(cfg, batch: int, decisions: int, seed: int) -> dict:
    """The teacher of ``cfg`` driving ``batch`` worlds for ``decisions`` decisions, each planned
    twice: numpy ``[decisions, batch]`` arrays ``a1``, ``a2`` (the two plans' actions; the
    first is executed), ``go_ok``, ``hold_ok`` (the first plan's), ``goal``, ``collision``."""
    if cfg.distill.teacher in distill.CARRYING:
        raise SystemExit(f"teacher {cfg.distill.teacher!r} keeps a memory; this diagnostic plans memoryless teachers")
    cfg = cfg.override({"ppo.num_envs": batch})
    trainer = get_trainer(cfg)
    runner = trainer.init(jax.random.PRNGKey(seed))
    env, params = trainer.env, trainer.env_params
    teacher = distill.teacher_policy(cfg, env, params)

    def twice(carry, ob, key):
        k1, k2 = jax.random.split(key)
        _, a1, e1 = teacher(carry, ob, k1)
        _, a2, _ = teacher(carry, ob, k2)
        return carry, a1, {"a2": a2, "go_ok": e1["go_ok"], "hold_ok": e1["hold_ok"]}

    record = lambda ob, action, ex, result: {"a1": action, **ex, "goal": result.goal, "collision": result.collision}
    keys = driver.step_keys(jax.random.PRNGKey(seed + 1), decisions, batch)
    run = jax.jit(lambda state, ob, k: driver.drive(
        env, twice, params, state, ob, jnp.zeros((batch,), jnp.int32), k, record=record, privileged=True,
        decision_interval=cfg.policy.decision_interval)[1])
    out = run(runner.env["env_state"], runner.env["ob"], keys)
    return {k: np.asarray(v) for k, v in out.items()}


def report(out: dict) -> list[str]:
    """The printed lines of :func:`labels`' arrays."""
    a1, a2, go, hold = out["a1"], out["a2"], out["go_ok"], out["hold_ok"]
    same = a1 == a2
    critical = distill.critical({"go_ok": go, "hold_ok": hold})
    lines = [f"decisions {a1.size}, goals {int(out['goal'].sum())}, collisions {int(out['collision'].sum())}",
             f"critical share {critical.mean():.3f}; labels on critical decisions (stop, creep, go) "
             f"{np.round(np.bincount(a1[critical], minlength=3) / max(critical.sum(), 1), 3).tolist()}",
             f"agreement with its own second plan {same.mean():.4f}"]
    for name, m in (("going and holding safe", go & hold), ("going only", go & ~hold),
                    ("holding only", ~go & hold), ("neither", ~go & ~hold)):
        agree = f"{same[m].mean():.4f}" if m.any() else "-"
        lines.append(f"  {name:24s} share {m.mean():.3f}  self-agreement {agree}")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/variants/distill_informed.yaml")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--decisions", type=int, default=256)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = jaxnav.load_config(args.config)
    print("\n".join(report(labels(cfg, args.batch, args.decisions, args.seed))))


if __name__ == "__main__":
    main()
