"""Live loggers (``run.loggers``): the config key, the scalar names, TensorBoard's and W&B's
records of a tiny run read back against its metrics.csv across an interrupt, a resume and a
resume from an older checkpoint (no step twice), and the error for a missing package."""

import glob
import json
import os
import struct
import sys

import numpy as np
import pytest
import yaml

import jaxnav
from jaxnav.config import LOGGER_NAMES, ConfigError, load_config
from jaxnav.learn import loggers, rundir
from tests.learn.conftest import TINY, tiny

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO)        # train.py and study.py (scripts at the repository root)
import study as study_cli  # noqa: E402
import train as train_cli  # noqa: E402

FAST = {"method.isi": "none", "method.tp": "none", "method.interactivity": False}
GOLDEN = os.path.join(REPO, "tests", "golden", "smoke.json")


def _has(module):
    try:
        __import__(module)
        return True
    except ImportError:
        return False


# ---------------------------------------------------------------------------------------------
# the config key and the names
# ---------------------------------------------------------------------------------------------

def test_loggers_key_parses_lists_from_the_command_line_and_keeps_csv_on():
    cfg = load_config(os.path.join(REPO, "configs", "smoke.yaml"), ["run.loggers=[csv,tensorboard]"])
    assert cfg.run.loggers == ("csv", "tensorboard")
    assert load_config(overrides=["run.loggers=[wandb, tensorboard]"]).run.loggers == ("csv", "tensorboard", "wandb")
    assert load_config(overrides=["run.loggers=tensorboard"]).run.loggers == ("csv", "tensorboard")
    assert load_config(overrides=["run.loggers=[]"]).run.loggers == ("csv",)
    assert load_config().run.loggers == ("csv",)
    assert cfg.to_dict()["run"]["loggers"] == ["csv", "tensorboard"]
    assert jaxnav.config.from_dict(cfg.to_dict()) == cfg and hash(jaxnav.config.from_dict(cfg.to_dict())) == hash(cfg)
    # where a run logs does not change what it compiles, and may change when it resumes
    smoke = load_config(os.path.join(REPO, "configs", "smoke.yaml"))
    assert rundir.compiled_config(cfg) == rundir.compiled_config(smoke)
    assert "run.loggers" in rundir.RESUMABLE_CHANGES


@pytest.mark.parametrize("value", ["[csv,mlflow]", "tensorbord", "3", "[[csv]]"])
def test_an_unknown_logger_is_a_config_error_naming_the_loggers(value):
    with pytest.raises(ConfigError, match="run.loggers") as e:
        load_config(overrides=[f"run.loggers={value}"])
    assert all(n in str(e.value) for n in LOGGER_NAMES)


def test_every_metrics_column_has_its_own_scalar():
    with open(GOLDEN) as f:
        columns = list(json.load(f)["metrics"][0])
    names = {c: loggers.scalar_name(c) for c in columns}
    assert names.pop("update") is None and names.pop("env_steps") is None
    assert len(set(names.values())) == len(names)
    assert names["completion_rate"] == "train/completion_rate"
    assert names["rollout_trait_acc"] == "train/rollout_trait_acc"
    assert names["completion_rate_seed0"] == "train/completion_rate_seed0"
    assert names["pg_loss"] == "loss/pg" and names["value_loss"] == "loss/value" and names["entropy"] == "loss/entropy"
    assert names["isi_trait_loss"] == "loss/isi_trait" and names["tp_loss"] == "loss/tp" and names["ade"] == "loss/ade"
    assert {n.split("/")[0] for n in names.values()} == {"train", "loss"}
    train = {c for c, n in names.items() if n.startswith("train/")}
    assert train == loggers.ROLLOUT_COLUMNS | {"completion_rate_seed0"}


def test_csv_alone_writes_nothing_beside_the_run(tmp_path):
    lg = loggers.Loggers(("csv",))
    lg.open(str(tmp_path), {"run": {"name": "x"}}, 0)
    lg.log([{"update": 1, "env_steps": 8, "pg_loss": 0.5}])
    lg.close()
    assert os.listdir(tmp_path) == []


def test_resuming_with_other_loggers_is_allowed(tmp_path):
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    jaxnav.config.save_config(tiny(**FAST), str(run_dir / "config.yaml"))
    rundir.check_resume(tiny(**FAST, **{"run.loggers": ["csv", "tensorboard", "wandb"]}), str(run_dir))


class _FakeWandb:
    """Records ``wandb.init``'s arguments and the logged steps (no W&B needed)."""

    def __init__(self):
        self.inits, self.logged = [], []

    def Settings(self, **kw):
        return kw

    def init(self, **kw):
        self.inits.append(kw)
        fake = self

        class Run:
            def log(self, values, step):
                fake.logged.append((kw["id"], step, values))

            def finish(self):
                pass

        return Run()


@pytest.mark.parametrize("mode", ["online", None])
def test_wandb_reopens_its_id_online_and_starts_a_run_per_process_offline(tmp_path, monkeypatch, mode):
    fake = _FakeWandb()
    monkeypatch.setitem(sys.modules, "wandb", fake)
    if mode is None:
        monkeypatch.delenv("WANDB_MODE", raising=False)
    else:
        monkeypatch.setenv("WANDB_MODE", mode)
    config = {"run": {"name": "r", "loggers": ["csv", "wandb"]}, "world": {"env": {"p_aggressive": 0.7}}}
    rows = [{"update": u, "env_steps": 8 * u, "pg_loss": 0.5 * u} for u in (1, 2, 3, 4)]
    for resume, chunk in ((0, rows[:2]), (2, rows[:4])):
        lg = loggers.Loggers(["csv", "wandb"])
        lg.open(str(tmp_path), config, resume)
        lg.log(chunk)
        lg.close()
    first, again = fake.inits
    assert first["config"] == {"run.name": "r", "run.loggers": ["csv", "wandb"], "world.env.p_aggressive": 0.7}
    assert first["dir"] == str(tmp_path) and first["name"] == first["group"] == "r"
    if mode == "online":
        assert "mode" not in first and first["resume"] == again["resume"] == "allow" and again["id"] == first["id"]
    else:
        assert first["mode"] == again["mode"] == "offline" and again["id"] == f"{first['id']}-u2"
    assert [(step, v) for _, step, v in fake.logged] == [(8 * u, {"loss/pg": 0.5 * u}) for u in (1, 2, 3, 4)]


def test_a_missing_package_is_an_error_naming_the_extra_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "tensorboardX", None)       # import tensorboardX fails
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump({**TINY, **FAST}))
    code = train_cli.main(["--config", str(config), "--quiet", "run.loggers=[csv,tensorboard]"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "tensorboardX" in err and "pip install 'jaxnav[tensorboard]'" in err
    assert not (tmp_path / "runs").exists()                       # nothing was trained or written
    with pytest.raises(ConfigError, match=r"jaxnav\[wandb\]"):
        monkeypatch.setitem(sys.modules, "wandb", None)
        loggers.check_available(("csv", "wandb"))


def test_study_loggers_apply_to_every_cell_and_a_missing_package_stops_it_first(tmp_path, monkeypatch, capsys):
    from jaxnav.study import plan

    spec = os.path.join(REPO, "studies", "paper.yaml")
    cells = plan(spec, "smoke", run_dir=str(tmp_path / "runs"), loggers=["tensorboard"]).cells
    assert cells and all(c.cfg.run.loggers == ("csv", "tensorboard") for c in cells)
    assert all(c.cfg.run.loggers == ("csv",) for c in plan(spec, "smoke", run_dir=str(tmp_path / "runs")).cells)
    monkeypatch.setitem(sys.modules, "wandb", None)
    code = study_cli.main(["--spec", spec, "--tier", "smoke", "--loggers", "wandb", "--results", str(tmp_path / "res"),
                           "--runs", str(tmp_path / "runs")])
    assert code == 2 and "pip install 'jaxnav[wandb]'" in capsys.readouterr().err
    assert not (tmp_path / "res").exists() and not (tmp_path / "runs").exists()     # not even the baselines


# ---------------------------------------------------------------------------------------------
# a tiny run, interrupted, resumed, and resumed again from its older checkpoint
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A tiny run with every installed logger: interrupted after its first chunk, resumed,
    resumed again from the first chunk's checkpoint, and run once more when finished."""
    pytest.importorskip("tensorboardX", reason="the tensorboard logger needs pip install 'jaxnav[tensorboard]'")
    root = tmp_path_factory.mktemp("logged")
    names = ["csv", "tensorboard"] + (["wandb"] if _has("wandb") else [])
    cfg = tiny(**FAST, **{"run.loggers": names})
    k = cfg.run.updates_per_chunk
    assert cfg.num_updates == 2 * k

    def stop_after_first(done, rows):
        if done == k:
            raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        mp.delenv("WANDB_MODE", raising=False)
        mp.setenv("WANDB_SILENT", "true")
        with pytest.raises(KeyboardInterrupt):
            jaxnav.train(cfg, quiet=True, on_chunk=stop_after_first)
        run_dir = root / "runs" / cfg.run.name
        first = json.loads((run_dir / loggers.STATE_FILE).read_text())
        jaxnav.train(cfg, quiet=True)
        # from the older checkpoint: updates 3.. are trained again but were logged already
        result = jaxnav.train(cfg, quiet=True, from_step=k)
        jaxnav.train(cfg, quiet=True)               # finished: no training, no logger opened
    return dict(cfg=cfg, run_dir=run_dir, names=names, first=first, metrics=result.metrics, root=root)


def _tfrecords(path):
    """The records of a TFRecord file (length, its CRC, data, its CRC)."""
    data = open(path, "rb").read()
    pos = 0
    while pos < len(data):
        (n,) = struct.unpack("<Q", data[pos:pos + 8])
        yield data[pos + 12:pos + 12 + n]
        pos += 12 + n + 4


def _tensorboard(run_dir):
    from tensorboardX.proto import event_pb2

    files = sorted(glob.glob(os.path.join(run_dir, "tensorboard", "events.out.tfevents.*")))
    events = []
    for path in files:
        for rec in _tfrecords(path):
            e = event_pb2.Event()
            e.ParseFromString(rec)
            events.append(e)
    return files, events


@pytest.mark.slow       # trains a tiny run
def test_tensorboard_scalars_are_the_metrics_rows_each_step_once(logged):
    files, events = _tensorboard(logged["run_dir"])
    assert len(files) == 3                                         # one per process that trained
    seen = {}
    for e in events:
        for v in e.summary.value:
            if v.metadata.plugin_data.plugin_name:
                continue                                          # the config (text, hparams)
            assert (v.tag, e.step) not in seen, f"{v.tag} at step {e.step} twice"
            seen[(v.tag, e.step)] = v.simple_value
    rows = logged["metrics"]
    assert [r["update"] for r in rows] == list(range(1, 2 * logged["cfg"].run.updates_per_chunk + 1))
    want = {(loggers.scalar_name(c), r["env_steps"]): np.float32(x) for r in rows for c, x in r.items()
            if loggers.scalar_name(c)}
    assert set(seen) == set(want)
    assert all(np.float32(seen[key]) == want[key] or (np.isnan(want[key]) and np.isnan(seen[key])) for key in want)
    assert logged["first"]["tensorboard"]["logged_through"] == logged["cfg"].run.updates_per_chunk
    state = json.loads((logged["run_dir"] / loggers.STATE_FILE).read_text())
    assert state["tensorboard"]["logged_through"] == rows[-1]["update"]


def test_an_evaluation_is_logged_once_per_tag_under_eval(tmp_path):
    pytest.importorskip("tensorboardX", reason="the tensorboard logger needs pip install 'jaxnav[tensorboard]'")
    rows = [{"p_aggressive": 0.5, "completion_rate_mean": 0.75, "collision_rate_mean": 0.25, "ade_mean": None}]
    values = loggers.eval_scalars(rows)
    assert values == {"eval/completion_rate": 0.75, "eval/collision_rate": 0.25}
    two = loggers.eval_scalars(rows + [{**rows[0], "p_aggressive": 0.9, "completion_rate_mean": 0.5}])
    assert two["eval/p=0.5/completion_rate"] == 0.75 and two["eval/p=0.9/completion_rate"] == 0.5
    config = tiny(**FAST).to_dict()
    for tag in ("update 4, 16 scenarios", "update 4, 16 scenarios", "update 4, 32 scenarios"):
        loggers.log_evaluation(["csv", "tensorboard"], str(tmp_path), config, 4, 512, values, tag)
    files, events = _tensorboard(tmp_path)
    assert len(files) == 2                                         # the repeated tag opened no writer
    logged = [(v.tag, e.step, v.simple_value) for e in events for v in e.summary.value
              if not v.metadata.plugin_data.plugin_name]
    assert sorted(logged) == sorted([("eval/completion_rate", 512, 0.75), ("eval/collision_rate", 512, 0.25)] * 2)
    loggers.log_evaluation(["csv"], str(tmp_path / "none"), config, 4, 512, values, "x")    # csv alone: nothing
    assert not (tmp_path / "none").exists()


@pytest.mark.slow       # trains a tiny run
def test_tensorboard_holds_the_config_once(logged):
    from tensorboardX.proto.plugin_hparams_pb2 import HParamsPluginData

    _, events = _tensorboard(logged["run_dir"])
    values = [v for e in events for v in e.summary.value]
    assert [v.tag for v in values if v.metadata.plugin_data.plugin_name == "text"] == ["config/text_summary"]
    starts = [v for v in values if v.tag == "_hparams_/session_start_info"]
    assert len(starts) == 1
    hp = HParamsPluginData.FromString(starts[0].metadata.plugin_data.content).session_start_info.hparams
    assert hp["ppo.num_envs"].number_value == 4 and hp["run.name"].string_value == "tiny"
    assert hp["run.loggers"].string_value == ",".join(logged["names"])
    assert hp["method.interactivity"].bool_value is False


def _wandb_records(path):
    """The protobuf records of a W&B ``.wandb`` file (a LevelDB-style log: a 7-byte header, then
    32 KiB blocks of chunks, each with a 7-byte header: CRC, length, type 1 full / 2 first /
    3 middle / 4 last)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = open(path, "rb").read()
    ident, magic, _ = struct.unpack("<4sHB", data[:7])
    assert ident == b":W&B" and magic == 0xBEE1
    pos, block, buf = 7, 32768, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:
            pos += left
            continue
        _, n, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if n == 0 and kind == 0:
            pos += left
            continue
        buf += data[pos + 7:pos + 7 + n]
        pos += 7 + n
        if kind in (1, 4):
            yield pb.Record.FromString(buf)
            buf = b""


@pytest.mark.slow       # trains a tiny run
def test_wandb_offline_history_is_the_metrics_rows_each_step_once(logged):
    pytest.importorskip("wandb", reason="the wandb logger needs pip install 'jaxnav[wandb]'")
    dirs = sorted(glob.glob(os.path.join(logged["run_dir"], "wandb", "offline-run-*")))
    assert len(dirs) == 3                                          # one W&B run per process, offline
    run_id = json.loads((logged["run_dir"] / loggers.STATE_FILE).read_text())["wandb"]["id"]
    seen, ids, groups, config = {}, set(), set(), {}
    for d in dirs:
        (path,) = glob.glob(os.path.join(d, "run-*.wandb"))
        for r in _wandb_records(path):
            kind = r.WhichOneof("record_type")
            if kind == "run":
                ids.add(r.run.run_id)
                groups.add(r.run.run_group)
                config.update({u.key: json.loads(u.value_json) for u in r.run.config.update})
            elif kind == "history":
                step = r.history.step.num
                for item in r.history.item:
                    key = item.key or "/".join(item.nested_key)         # train/x is stored nested
                    if not key.startswith("_"):
                        assert (key, step) not in seen, f"{key} at step {step} twice"
                        seen[(key, step)] = json.loads(item.value_json)
    k = logged["cfg"].run.updates_per_chunk
    assert ids == {run_id, f"{run_id}-u{k}", f"{run_id}-u{2 * k}"} and groups == {"tiny"}
    assert config["ppo.num_envs"] == 4 and config["run.loggers"] == logged["names"]
    want = {(loggers.scalar_name(c), r["env_steps"]): x for r in logged["metrics"] for c, x in r.items()
            if loggers.scalar_name(c)}
    assert set(seen) == set(want)
    assert all(seen[key] == want[key] for key in want)
    assert not os.path.exists(logged["root"] / "wandb")           # all of it under the run directory
