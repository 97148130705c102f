"""Config schema: defaults, YAML files, overrides, and clear errors before any work."""

import glob
import os

import warnings

import numpy as np
import pytest

import jaxnav
from jaxnav.config import ConfigError, TrainConfig, env_overrides, load_config, parse_overrides

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_defaults_are_the_full_method():
    cfg = load_config()
    assert (cfg.method.isi, cfg.method.tp, cfg.method.interactivity, cfg.encoder.kind, cfg.method.algo) == (
        "a", "weighted", True, "st_gat", "ppo")
    assert cfg.ppo.lr_policy == 1e-4 and cfg.ppo.lr_value == 1e-3 and cfg.auxiliary.lr == 1e-3
    assert cfg.spec.states("train") == "gt" and cfg.spec.states("test") == "inferred"


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "configs", "**", "*.yaml"), recursive=True)))
def test_every_shipped_config_loads_in_sections(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # no shipped file uses a flat key
        cfg = load_config(path)
    assert isinstance(cfg, TrainConfig) and cfg.ppo.total_env_steps >= cfg.steps_per_update


def test_overrides_and_env_keys():
    cfg = load_config(os.path.join(ROOT, "configs", "smoke.yaml"),
                      overrides=["ppo.lr_policy=3e-4", "world.env.p_aggressive=0.7", "method.interactivity=false",
                                 "method.tp=equal"])
    assert cfg.ppo.lr_policy == 3e-4 and cfg.world.env == {"p_aggressive": 0.7} and not cfg.method.interactivity
    assert cfg.env_params().p_aggressive == 0.7
    assert cfg.label.endswith(" [p(Aggressive) 0.7]")          # the training world's p names the run
    assert cfg.encoder.hidden == 16                               # the file's value kept beside the overrides
    assert parse_overrides(["ppo.num_envs=32"]) == {"ppo": {"num_envs": 32}}
    assert load_config(overrides={"ppo.total_env_steps": 2e6}).ppo.total_env_steps == 2_000_000
    assert load_config(overrides={"ppo": {"lr_value": 5e-4}}).ppo.lr_value == 5e-4
    # override / replace give validated copies
    assert cfg.override(["run.seed=3"]).run.seed == 3 and cfg.replace(ppo={"num_envs": 16}).ppo.num_envs == 16
    assert cfg.replace(ppo={"num_envs": 16}).ppo.rollout_len == cfg.ppo.rollout_len


def test_flat_keys_still_load_with_a_warning_naming_the_new_key(tmp_path):
    from jaxnav.config_compat import FlatKeyWarning

    with pytest.warns(FlatKeyWarning, match=r"'ppo\.lr_policy'"):
        cfg = load_config(overrides=["lr_policy=2e-3"])
    assert cfg.ppo.lr_policy == 2e-3
    # a flat key overrides one key of a sectioned file, not its whole section
    with pytest.warns(FlatKeyWarning, match=r"'encoder\.kind'"):
        gcn = load_config(os.path.join(ROOT, "configs", "smoke.yaml"), overrides=["encoder=st_gcn"])
    assert (gcn.encoder.kind, gcn.encoder.hidden) == ("st_gcn", 16)
    with pytest.warns(FlatKeyWarning):
        assert load_config(os.path.join(ROOT, "configs", "smoke.yaml"), overrides={"encoder": "lstm"}).encoder.hidden == 16
    with pytest.warns(FlatKeyWarning, match=r"world\.env\.p_aggressive"):
        assert load_config(overrides=["env.p_aggressive=0.7"]).world.env == {"p_aggressive": 0.7}
    flat = tmp_path / "flat.yaml"
    flat.write_text("name: old\nencoder: st_gcn\nhidden: 32\nenv: {p_aggressive: 0.6}\npretrain_env_steps: 1000\n")
    with pytest.warns(FlatKeyWarning, match=r"encoder -> encoder\.kind"):
        old = load_config(flat)
    assert (old.run.name, old.encoder.kind, old.encoder.hidden, old.world.env["p_aggressive"],
            old.counterfactual.env_steps) == ("old", "st_gcn", 32, 0.6, 1000)
    # the flat and the sectioned spelling of a config are the same config
    assert old == load_config(overrides={"run.name": "old", "encoder": {"kind": "st_gcn", "hidden": 32},
                                         "world.env.p_aggressive": 0.6, "counterfactual.env_steps": 1000})


def test_sections_check_their_own_keys_and_research_toggles_are_marked():
    from jaxnav.config import PPOConfig, research_keys

    with pytest.raises(ConfigError, match="ppo.num_minibatches"):
        PPOConfig(num_envs=8, num_minibatches=3).check()
    PPOConfig(num_envs=8, num_minibatches=4).check()
    assert "encoder.relative_edges" in research_keys() and "ppo.lr_policy" not in research_keys()
    assert research_keys(load_config()) == []
    assert research_keys(load_config(overrides=["encoder.motion_inputs=true"])) == ["encoder.motion_inputs"]
    with pytest.raises(ConfigError, match="unknown config key 'ppo.lr_actor'"):
        load_config(overrides=["ppo.lr_actor=1e-3"])
    with pytest.raises(ConfigError, match="unknown config key 'optimizer'"):
        load_config(overrides={"optimizer": {"lr": 1}})


def test_env_overrides_are_typed_and_checked():
    over = env_overrides(["vehicle_spawn_rate=0.4", "pedestrians=false", "max_steps=100"])
    assert over == {"vehicle_spawn_rate": 0.4, "pedestrians": False, "max_steps": 100}
    assert isinstance(over["max_steps"], int) and isinstance(over["vehicle_spawn_rate"], float)
    params = jaxnav.make("t_junction").default_params.replace(**over)
    assert params.p_yield_conservative == 1.0 and params.vehicle_spawn_rate == 0.4   # layout defaults kept
    assert env_overrides([]) == {}
    for bad, key in [(["speed=3"], "env.speed"), (["p_aggressive=2"], "p_aggressive"),
                     (["vehicle_spawn_rate"], "field=value"), (["max_steps=1.5"], "max_steps")]:
        with pytest.raises(ConfigError, match=key):
            env_overrides(bad)


@pytest.mark.parametrize("over,key", [
    (["learning_rate=1e-3"], "learning_rate"),
    (["ppo.num_envs=abc"], "ppo.num_envs"),
    (["ppo.num_envs=1.5"], "ppo.num_envs"),
    (["method.isi=f"], "method.isi"),
    (["encoder.kind=transformer"], "encoder.kind"),
    (["gamma=1.5"], "gamma"),
    (["world.env.p_aggressive=1.5"], "p_aggressive"),
    (["world.env.obs_noise_std=-1"], "obs_noise_std"),
    (["world.env.speed_limit=3"], "world.env.speed_limit"),
    (["ppo.num_minibatches=3"], "ppo.num_minibatches"),
    (["method.tp=weighted", "method.interactivity=false"], "method.tp"),
    (["method.interactivity=true", "method.tp=none"], "method.interactivity"),
    (["ppo.lr_policy=0"], "ppo.lr_policy"),
    (["method.interactivity=maybe"], "method.interactivity"),
    (["method.isi=none", "method.tp=none", "method.interactivity=false", "inference_pretrain.env_steps=100000"],
     "inference_pretrain.env_steps"),
    (["method.isi=gt", "inference_pretrain.env_steps=100000"], "inference_pretrain.env_steps"),
    (["inference_pretrain.env_steps=-1"], "inference_pretrain.env_steps"),
    (["inference_pretrain.env_steps=1000"], r"inference_pretrain.env_steps' \(1000\) is less than one"),
    (["inference_pretrain.lr=0"], "inference_pretrain.lr"),
    (["inference_pretrain.rollout_len=0"], "inference_pretrain.rollout_len"),
    (["method.isi=gt", "inference_pretrain.from_run=runs/identify/four_way"], "inference_pretrain.from_run"),
    (["inference_pretrain.from_run=runs/identify/four_way", "inference_pretrain.env_steps=100000"],
     "inference_pretrain.from_run"),
    (["auxiliary.tp_loss_weight=-0.5"], "auxiliary.tp_loss_weight"),
    (["world.p_aggressive_spread=0.6"], "world.p_aggressive_spread"),         # 0.5 + 0.6 > 1
    (["world.p_aggressive_spread=-0.7"], "world.p_aggressive_spread"),
    (["run.devices=0"], "run.devices"),
    (["ppo=3"], "section 'ppo' must be a mapping"),
])
def test_bad_config_names_the_key(over, key):
    with pytest.raises(ConfigError, match=key):
        load_config(overrides=over)


def test_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a\n- b\n")
    with pytest.raises(ConfigError):
        load_config(bad)
    child = tmp_path / "child.yaml"
    (tmp_path / "parent.yaml").write_text("ppo:\n  num_envs: 16\nencoder:\n  hidden: 32\n")
    child.write_text("base: parent.yaml\nencoder:\n  hidden: 8\n")
    cfg = load_config(child)
    assert cfg.ppo.num_envs == 16 and cfg.encoder.hidden == 8


def test_config_is_hashable_and_replace_validates():
    cfg = jaxnav.load_config()
    assert hash(cfg) == hash(load_config())
    with pytest.raises(ConfigError, match="isi"):
        cfg.override({"method.isi": "z"})


def test_discount_is_stated_per_second_and_old_keys_are_named():
    from jaxnav.config import load_saved_config

    cfg = load_config(None, {"ppo.gamma_per_s": 0.9, "ppo.gae_lambda_per_s": 0.6, "policy.decision_interval": 3})
    np.testing.assert_allclose(cfg.gamma, 0.9 ** 0.3)          # per 0.3 s decision
    np.testing.assert_allclose(cfg.gamma_step, 0.9 ** 0.1)     # per simulator step
    np.testing.assert_allclose(cfg.gae_lambda, 0.6 ** 0.3)
    assert cfg.steps_per_update == cfg.ppo.num_envs * cfg.ppo.rollout_len * 3
    with pytest.raises(ConfigError, match="gamma_per_s"):
        load_config(None, ["gamma=0.99"])
    with pytest.raises(ConfigError, match="gamma_per_s"):
        load_config(None, ["ppo.gamma=0.99"])
    # an old run's flat config.yaml reads with the same meaning (per 0.1 s step, one decision each)
    old = {"name": "old", "hidden": 16, "gamma": 0.99, "gae_lambda": 0.95}
    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # a saved run loads silently
        up = load_saved_config(old)
    np.testing.assert_allclose(up.gamma, 0.99)
    np.testing.assert_allclose(up.gae_lambda, 0.95)
    assert up.policy.decision_interval == 1 and not up.ppo.bootstrap_truncation and up.ppo.lr_schedule == "constant"
    assert up.policy.input == "flat" and up.encoder.hidden == 16
    assert load_saved_config(cfg.to_dict()) == cfg                 # today's nested form round-trips
    with pytest.raises(ConfigError, match="policy.decision_interval"):
        load_config(None, ["policy.decision_interval=0"])


def test_rollout_shorter_than_the_prediction_horizon_is_a_config_error():
    """The targets look ``horizon`` decisions ahead inside a segment: a shorter segment is named
    at load time, not deep in the targets as a broadcasting error."""
    with pytest.raises(ConfigError, match="'ppo.rollout_len' \\(8\\) must exceed 'auxiliary.horizon' \\(10\\)"):
        load_config(None, ["ppo.rollout_len=8"])
    with pytest.raises(ConfigError, match="rollout_len"):
        load_config(None, ["ppo.rollout_len=10", "auxiliary.horizon=10"])
    with pytest.raises(ConfigError, match="counterfactual.rollout_len"):
        load_config(None, ["counterfactual.rollout_len=10"])
    # without the counterfactual predictor no pre-training runs, so its segment is not checked
    assert load_config(None, ["counterfactual.rollout_len=10", "method.isi=none", "method.tp=none",
                              "method.interactivity=false"])
    assert load_config(None, ["ppo.rollout_len=11"]).ppo.rollout_len == 11


def test_isi_pretrain_config_follows_the_run():
    from jaxnav.learn.run import isi_pretrain_config

    cfg = load_config(overrides=["inference_pretrain.env_steps=600000", "policy.decision_interval=3",
                                 "encoder.motion_inputs=true", "run.seed=5"])
    ic = isi_pretrain_config(cfg)
    # 32 environments x 33 decisions of 3 steps = 3,168 steps per iteration -> 189 whole iterations
    assert (ic.num_envs, ic.rollout_len, ic.observe_every, ic.iterations) == (32, 99, 3, 189)
    assert (ic.epochs, ic.lr, ic.lr_schedule, ic.seed, ic.ego_policy) == (8, 2e-3, "cosine", 5, "mixed")
    e = ic.encoder
    assert (e.hidden, e.kind, e.motion_inputs, e.relative_edges) == (64, "st_gat", True, False)


def test_save_config_is_atomic(tmp_path, monkeypatch):
    """A write that fails part-way leaves the earlier config.yaml whole (eval.py may be reading it)."""
    from jaxnav import config as C

    path = str(tmp_path / "config.yaml")
    first = load_config(overrides=["encoder.hidden=16"])
    C.save_config(first, path)
    assert load_config(path) == first

    def broken_dump(data, f, **kw):
        f.write("name: half")
        raise OSError("disk full")

    monkeypatch.setattr(C.yaml, "safe_dump", broken_dump)
    with pytest.raises(OSError, match="disk full"):
        C.save_config(first.replace(encoder={"hidden": 32}), path)
    monkeypatch.undo()
    assert load_config(path) == first
    assert os.listdir(tmp_path) == ["config.yaml"]          # no temporary file left behind


@pytest.mark.slow
def test_a_run_directory_with_a_flat_config_loads_and_evaluates_to_its_saved_numbers(tmp_path):
    """tests/data/flat_run was trained (configs/smoke.yaml) and evaluated by the jaxnav whose
    configs were one flat mapping; read through the compatibility module it gives the same
    config and, re-evaluated from its checkpoint, the numbers its own eval.json recorded."""
    import json
    import shutil

    from jaxnav.evaluate import evaluate
    from jaxnav.learn.rundir import load_run

    run = tmp_path / "flat_run"
    shutil.copytree(os.path.join(ROOT, "tests", "data", "flat_run"), run)
    saved = json.loads((run / "eval.json").read_text())["four_way|p=0.5|peds|none|n=16"]
    os.remove(run / "eval.json")                                  # no cache: evaluate for real
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = load_run(str(run))
    smoke = load_config(os.path.join(ROOT, "configs", "smoke.yaml"))
    assert result.cfg == smoke.override({"run.name": "oldsmoke", "run.run_dir": "/tmp/oldruns"})
    assert result.step == 8
    row = evaluate(result, episodes=16).rows[0]
    for m in ("completion_rate", "collision_rate", "timeout_rate", "trait_acc", "intention_acc", "ade"):
        np.testing.assert_allclose(row[f"{m}_mean"], saved[f"{m}_mean"], rtol=1e-5, atol=1e-6, err_msg=m)
