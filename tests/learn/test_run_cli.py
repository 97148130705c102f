"""The training driver and the command lines around it: metrics.csv across a resume, the
compiled-config key, argument parsing, and a damaged newest checkpoint (clear error, exit 2, no
tracebacks; the older checkpoint it names is used with ``--from-step``)."""

import csv
import json
import os
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest
import yaml

import jaxnav
from jaxnav.learn import rundir
from jaxnav import checkpoint
from jaxnav.checkpoint import CheckpointError
from jaxnav.learn import run as run_mod
from tests.learn.conftest import TINY, tiny

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO)        # train.py and eval.py (scripts at the repository root)
import eval as eval_cli  # noqa: E402
import train as train_cli  # noqa: E402

pytestmark = pytest.mark.slow   # trains or compiles whole runs (see pyproject markers)

FAST = {"method.isi": "none", "method.tp": "none", "method.interactivity": False}
NAME = "tiny"   # run_dir is the default "runs", relative to the working directory


def _tree_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny run of two chunks (updates 2 and 4), interrupted after the first and resumed; the
    metrics.csv text after each, and the intact params of both checkpoints."""
    root = tmp_path_factory.mktemp("trained")
    cfg = tiny(**FAST)
    assert cfg.num_updates == 2 * cfg.run.updates_per_chunk

    def stop_after_first(done, rows):
        if done == cfg.run.updates_per_chunk:
            raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        with pytest.raises(KeyboardInterrupt):
            jaxnav.train(cfg, quiet=True, on_chunk=stop_after_first)
        run_dir = root / "runs" / NAME
        first_csv = (run_dir / "metrics.csv").read_text()
        result = jaxnav.train(cfg, quiet=True)
        final_csv = (run_dir / "metrics.csv").read_text()
        params = {s: run_mod.load_run(os.path.join("runs", NAME), step=s).params for s in (2, 4)}
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, **FAST}))
    return dict(cfg=cfg, root=root, run_dir=run_dir, config=config, first_csv=first_csv, final_csv=final_csv,
                result=result, params=params)


# ---------------------------------------------------------------------------------------------
# metrics.csv across a resume
# ---------------------------------------------------------------------------------------------

def test_resume_keeps_the_earlier_metrics_rows_byte_identical(trained):
    first, final = trained["first_csv"].splitlines(), trained["final_csv"].splitlines()
    k = trained["cfg"].run.updates_per_chunk
    assert len(first) == 1 + k and len(final) == 1 + 2 * k
    assert final[:1 + k] == first                      # header and the first chunk's rows, as written
    rows = list(csv.DictReader(trained["final_csv"].splitlines()))
    assert [r["update"] for r in rows] == [str(u) for u in range(1, 2 * k + 1)]
    assert [r["env_steps"] for r in rows] == [str(u * trained["cfg"].steps_per_update) for u in range(1, 2 * k + 1)]
    back = run_mod.read_metrics(str(trained["run_dir"] / "metrics.csv"))
    assert all(type(r["update"]) is int and type(r["env_steps"]) is int for r in back)
    assert all(type(r["value_loss"]) is float for r in back)
    assert back == trained["result"].metrics


def test_read_and_write_metrics_round_trip_the_text(tmp_path):
    path = tmp_path / "m.csv"
    text = "update,env_steps,loss,rate\n1,128,0.5,nan\n2,256,1e-07,-0.0\n3,384,2.0,inf\n"
    path.write_text(text)
    rows = run_mod.read_metrics(str(path))
    assert rows[0]["update"] == 1 and type(rows[0]["update"]) is int and type(rows[0]["loss"]) is float
    run_mod.write_metrics(str(path), rows)
    assert path.read_text().replace("\r\n", "\n") == text


# ---------------------------------------------------------------------------------------------
# the compiled-config key
# ---------------------------------------------------------------------------------------------

def test_compiled_config_normalises_only_what_does_not_change_compiled_code():
    base = tiny(**FAST)
    other = base.override({"run.name": "other", "run.run_dir": "elsewhere", "ppo.total_env_steps": 10 ** 6,
                           "run.eval_episodes": 7, "run.seed": 3, "run.num_seeds": 4, "inference_pretrain.epochs": 3,
                           "inference_pretrain.lr": 1e-2})
    assert run_mod.compiled_config(base) == run_mod.compiled_config(other)
    assert run_mod.compiled_config(base) != run_mod.compiled_config(base.override({"encoder.hidden": 16}))
    assert run_mod.compiled_config(base) == base.override(rundir._NOT_COMPILED)
    assert run_mod.get_trainer(base) is run_mod.get_trainer(other)


# ---------------------------------------------------------------------------------------------
# argument parsing
# ---------------------------------------------------------------------------------------------

def test_overrides_may_stand_anywhere_among_the_options():
    args = train_cli.parse_args(["--config", "c.yaml", "--quiet", "lr_policy=3e-4", "--fresh", "total_env_steps=1e5"])
    assert args.config == "c.yaml" and args.quiet and args.fresh and not args.no_eval
    assert args.overrides == ["lr_policy=3e-4", "total_env_steps=1e5"]
    args = train_cli.parse_args(["encoder.hidden=16", "--from-step", "4", "world.env.p_aggressive=0.7", "--no-eval"])
    assert args.from_step == 4 and args.no_eval and args.overrides == ["encoder.hidden=16", "world.env.p_aggressive=0.7"]
    assert train_cli.parse_args([]).overrides == []


@pytest.mark.parametrize("argv", [["--from-step", "2", "--fresh"], ["--from-step", "-1"], ["--from-step", "x"],
                                  ["--no-such-option"]])
def test_bad_train_options_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        train_cli.parse_args(argv)
    assert e.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_unknown_config_key_exits_2_with_a_clear_message(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump({**TINY, **FAST}))
    code = train_cli.main(["--config", str(config), "--quiet", "no_such_key=1", "--fresh", "encoder.hidden=8"])
    err = capsys.readouterr().err
    assert code == 2
    assert "unknown config key 'no_such_key'" in err and "Traceback" not in err
    assert not (tmp_path / "runs").exists()            # nothing was trained or written


def test_eval_from_step_needs_run(capsys):
    with pytest.raises(SystemExit) as e:
        eval_cli.main(["--compare", "runs/a", "--from-step", "2"])
    assert e.value.code == 2 and "--from-step" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# a damaged newest checkpoint
# ---------------------------------------------------------------------------------------------

def _damaged_copy(trained, dest):
    """A copy of the trained run under ``dest/runs/`` whose newest checkpoint (4) has its biggest
    array data file emptied (the older checkpoint 2 stays intact)."""
    run_dir = dest / "runs" / NAME
    shutil.copytree(trained["run_dir"], run_dir)
    ckpt = run_dir / "checkpoints"
    assert checkpoint.all_steps(str(ckpt)) == [2, 4]
    data = [p for p in (ckpt / "4").rglob("*") if p.is_file() and p.parent.name == "d"]
    max(data, key=lambda p: p.stat().st_size).write_bytes(b"")
    return run_dir


def _run_script(script, args, cwd):
    return subprocess.Popen([sys.executable, os.path.join(REPO, script), *args], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_damaged_newest_checkpoint_exits_2_without_tracebacks_and_names_the_older_one(trained, tmp_path):
    _damaged_copy(trained, tmp_path)
    # both scripts at once (each starts JAX); resume of the damaged run, and its evaluation
    procs = {"train": _run_script("train.py", ["--config", str(trained["config"]), "--quiet"], tmp_path),
             "eval": _run_script("eval.py", ["--run", os.path.join("runs", NAME), "--episodes", "2"], tmp_path)}
    for which, p in procs.items():
        out, err = p.communicate(timeout=300)
        assert p.returncode == 2, (which, out, err)
        assert "Traceback" not in err and "Event loop is closed" not in err and "never retrieved" not in err, \
            (which, err)
        assert "error: checkpoint 4 in" in err and "could not be restored" in err, (which, err)
        assert "older checkpoint 2 is intact" in err and "--from-step 2" in err, (which, err)
    assert checkpoint.all_steps(str(tmp_path / "runs" / NAME / "checkpoints")) == [2, 4]   # nothing was changed


def test_load_run_loads_the_older_checkpoint_of_a_damaged_run(trained, tmp_path):
    run_dir = str(_damaged_copy(trained, tmp_path))
    with pytest.raises(CheckpointError, match=r"older checkpoint 2 is intact.*--from-step 2") as e:
        run_mod.load_run(run_dir)
    assert e.value.intact_steps == (2,) and e.value.step == 4
    result = run_mod.load_run(run_dir, step=2)
    assert result.step == 2 and _tree_equal(result.params, trained["params"][2])
    assert [r["update"] for r in result.metrics] == [1, 2]           # the rows up to its checkpoint
    with pytest.raises(CheckpointError, match="no checkpoint 3 .*holds 2 and 4"):
        run_mod.load_run(run_dir, step=3)


def test_eval_from_step_evaluates_the_older_checkpoint(trained, tmp_path, monkeypatch, capsys):
    _damaged_copy(trained, tmp_path)
    monkeypatch.chdir(tmp_path)
    run = os.path.join("runs", NAME)
    assert eval_cli.main(["--run", run, "--episodes", "2", "--from-step", "2"]) == 0
    out = capsys.readouterr().out
    assert NAME in out and "2x1" in out
    rows = json.loads((tmp_path / run / "eval.json").read_text())
    assert [r["checkpoint_step"] for r in rows.values()] == [2]      # the checkpoint evaluated
    # same numbers as evaluating the intact checkpoint 2 directly
    from jaxnav.evaluate import evaluate

    direct = evaluate(run_mod.load_run(str(trained["run_dir"]), step=2), episodes=2)
    (row,) = rows.values()
    assert row["completion_rate_mean"] == pytest.approx(direct.rows[0]["completion_rate_mean"])
    assert row["collision_rate_mean"] == pytest.approx(direct.rows[0]["collision_rate_mean"])


def test_train_from_step_resumes_from_the_older_checkpoint(trained, tmp_path, monkeypatch, capsys):
    run_dir = _damaged_copy(trained, tmp_path)
    monkeypatch.chdir(tmp_path)
    ckpt = str(run_dir / "checkpoints")
    code = train_cli.main(["--config", str(trained["config"]), "--quiet", "--from-step", "2", "--no-eval"])
    assert code == 0, capsys.readouterr().err
    assert "finished tiny" in capsys.readouterr().out
    assert checkpoint.all_steps(ckpt) == [2, 4]
    assert sorted(os.listdir(ckpt)) == ["2", "4"]                   # the damaged 4 was replaced, no leftovers
    # training from checkpoint 2 again gives exactly the uninterrupted run
    resumed = run_mod.load_run(str(run_dir))
    assert resumed.step == 4 and _tree_equal(resumed.params, trained["params"][4])
    assert (run_dir / "metrics.csv").read_text() == trained["final_csv"]


def test_train_from_step_drops_the_later_checkpoints_and_rows_at_once(trained, tmp_path, monkeypatch):
    """Shortened to end at checkpoint 2, nothing is trained: the run is left at checkpoint 2."""
    run_dir = _damaged_copy(trained, tmp_path)
    monkeypatch.chdir(tmp_path)
    cfg = trained["cfg"]
    with pytest.raises(ValueError, match="resume=False"):
        jaxnav.train(cfg, resume=False, from_step=2)
    with pytest.raises(CheckpointError, match="no checkpoint 3 .*holds 2 and 4"):
        jaxnav.train(cfg, quiet=True, from_step=3)
    assert checkpoint.all_steps(str(run_dir / "checkpoints")) == [2, 4]         # a failed try changes nothing
    short = cfg.override({"ppo.total_env_steps": cfg.run.updates_per_chunk * cfg.steps_per_update})
    result = jaxnav.train(short, quiet=True, from_step=2)
    assert result.step == 2 and _tree_equal(result.params, trained["params"][2])
    assert sorted(os.listdir(run_dir / "checkpoints")) == ["2"]
    k = cfg.run.updates_per_chunk
    assert (run_dir / "metrics.csv").read_text().splitlines() == trained["final_csv"].splitlines()[:1 + k]


# ---------------------------------------------------------------------------------------------
# the supervised inference reader: train.py --reader
# ---------------------------------------------------------------------------------------------

def test_reader_command_trains_resumes_and_starts_a_run(tmp_path, capsys):
    """``train.py --reader`` trains the inference network alone into runs/<name>_reader (whole
    segments: 96 steps of 4 x 4 decisions are 6 iterations, checkpointed), a second call resumes it (nothing left to train: the same
    network), and ``inference_pretrain.from_run`` starts an RL run's inference network from it."""
    config = tmp_path / "reader.yaml"
    config.write_text(yaml.safe_dump({**TINY, "method.isi": "a", "method.tp": "none", "method.interactivity": False,
                                      "run.run_dir": str(tmp_path), "run.eval_episodes": 4,
                                      "inference_pretrain.env_steps": 2 * 4 * 4 * 3,
                                      "inference_pretrain.num_envs": 4, "inference_pretrain.rollout_len": 4,
                                      "inference_pretrain.epochs": 1}))
    assert train_cli.main(["--config", str(config), "--reader", "--quiet"]) == 0
    out = capsys.readouterr().out
    reader = tmp_path / "tiny_reader"
    assert "finished reader" in out and "6 iterations" in out and "held-out (4 fixed scenarios): trait" in out
    assert f"inference_pretrain.from_run={reader}" in out and checkpoint.latest_step(str(reader)) == 6
    cfg = jaxnav.load_config(str(config))
    first, hist, _, env = run_mod.train_reader(cfg, quiet=True)     # resumes: already finished
    again, hist2, _, _ = run_mod.train_reader(cfg, quiet=True)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(again)))
    assert all(np.array_equal(a, b) for a, b in zip(hist, hist2))
    # an RL run started from it reads the reader's encoder and head (4 slots x width 8)
    rl = cfg.override({"inference_pretrain.env_steps": 0, "inference_pretrain.from_run": str(reader)})
    assert env == run_mod.get_trainer(rl).env
    params, _ = run_mod.isi_from_run(rl, env)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(first)))
    # what cannot be a reader is refused before any work, with exit status 2
    assert train_cli.main(["--config", str(config), "--reader", "--quiet", "inference_pretrain.env_steps=0"]) == 2
    assert "inference_pretrain.env_steps' is 0" in capsys.readouterr().err
    assert train_cli.main(["--config", str(config), "--reader", "--quiet", "method.isi=gt",
                           "inference_pretrain.env_steps=0"]) == 2
    assert "method.isi 'gt' has none" in capsys.readouterr().err
