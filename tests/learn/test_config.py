"""Config schema: defaults, YAML files, overrides, and clear errors before any work."""

import glob
import os

import numpy as np
import pytest

import jaxnav
from jaxnav.config import ConfigError, TrainConfig, env_overrides, load_config, parse_overrides

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_defaults_are_the_full_method():
    cfg = load_config()
    assert (cfg.method.isi, cfg.method.tp, cfg.method.interactivity, cfg.encoder.kind, cfg.method.algo) == ("a", "weighted", True, "st_gat", "ppo")
    assert cfg.ppo.lr_policy == 1e-4 and cfg.ppo.lr_value == 1e-3 and cfg.auxiliary.lr == 1e-3
    assert cfg.spec.states("train") == "gt" and cfg.spec.states("test") == "inferred"


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(ROOT, "configs", "**", "*.yaml"), recursive=True)))
def test_every_shipped_config_loads(path):
    cfg = load_config(path)
    assert isinstance(cfg, TrainConfig) and cfg.num_updates >= 1


def test_overrides_and_env_keys():
    cfg = load_config(os.path.join(ROOT, "configs", "smoke.yaml"),
                      overrides=["lr_policy=3e-4", "env.p_aggressive=0.7", "interactivity=false", "tp=equal"])
    assert cfg.ppo.lr_policy == 3e-4 and cfg.world.env == {"p_aggressive": 0.7} and not cfg.method.interactivity
    assert cfg.env_params().p_aggressive == 0.7
    assert parse_overrides(["num_envs=32"]) == {"num_envs": 32}
    assert load_config(overrides={"total_env_steps": 2e6}).total_env_steps == 2_000_000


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
    (["num_envs=abc"], "num_envs"),
    (["num_envs=1.5"], "num_envs"),
    (["isi=f"], "isi"),
    (["encoder=transformer"], "encoder"),
    (["gamma=1.5"], "gamma"),
    (["env.p_aggressive=1.5"], "p_aggressive"),
    (["env.obs_noise_std=-1"], "obs_noise_std"),
    (["env.speed_limit=3"], "env.speed_limit"),
    (["num_minibatches=3"], "num_minibatches"),
    (["tp=weighted", "interactivity=false"], "tp"),
    (["interactivity=true", "tp=none"], "interactivity"),
    (["lr_policy=0"], "lr_policy"),
    (["interactivity=maybe"], "interactivity"),
    (["isi=none", "tp=none", "interactivity=false", "isi_pretrain_env_steps=100000"], "isi_pretrain_env_steps"),
    (["isi=gt", "isi_pretrain_env_steps=100000"], "isi_pretrain_env_steps"),
    (["isi_pretrain_env_steps=-1"], "isi_pretrain_env_steps"),
    (["isi_pretrain_env_steps=1000"], r"isi_pretrain_env_steps' \(1000\) is less than one"),
    (["isi_pretrain_lr=0"], "isi_pretrain_lr"),
    (["isi_pretrain_rollout_len=0"], "isi_pretrain_rollout_len"),
    (["isi=gt", "isi_pretrain_from=runs/identify/four_way"], "isi_pretrain_from"),
    (["isi_pretrain_from=runs/identify/four_way", "isi_pretrain_env_steps=100000"], "isi_pretrain_from"),
    (["tp_loss_weight=-0.5"], "tp_loss_weight"),
    (["train_p_aggressive_spread=0.6"], "train_p_aggressive_spread"),         # 0.5 + 0.6 > 1
    (["train_p_aggressive_spread=-0.7"], "train_p_aggressive_spread"),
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
    (tmp_path / "parent.yaml").write_text("num_envs: 16\nhidden: 32\n")
    child.write_text("base: parent.yaml\nhidden: 8\n")
    cfg = load_config(child)
    assert cfg.ppo.num_envs == 16 and cfg.encoder.hidden == 8


def test_config_is_hashable_and_replace_validates():
    cfg = jaxnav.load_config()
    assert hash(cfg) == hash(load_config())
    with pytest.raises(ConfigError, match="isi"):
        cfg.override({"method.isi": "z"})


def test_discount_is_stated_per_second_and_old_keys_are_named():
    from jaxnav.config import ConfigError, from_dict, upgrade_legacy

    cfg = load_config(None, {"gamma_per_s": 0.9, "gae_lambda_per_s": 0.6, "decision_interval": 3})
    np.testing.assert_allclose(cfg.gamma, 0.9 ** 0.3)          # per 0.3 s decision
    np.testing.assert_allclose(cfg.gamma_step, 0.9 ** 0.1)     # per simulator step
    np.testing.assert_allclose(cfg.gae_lambda, 0.6 ** 0.3)
    assert cfg.steps_per_update == cfg.ppo.num_envs * cfg.ppo.rollout_len * 3
    with pytest.raises(ConfigError, match="gamma_per_s"):
        load_config(None, ["gamma=0.99"])
    # an old run's config.yaml reads with the same meaning (per 0.1 s step, one decision each)
    old = {k: v for k, v in cfg.to_dict().items()
           if k not in ("gamma_per_s", "gae_lambda_per_s", "decision_interval", "bootstrap_truncation",
                        "ent_schedule", "ent_coef_end", "lr_schedule")}
    up = from_dict(upgrade_legacy({**old, "gamma": 0.99, "gae_lambda": 0.95}))
    np.testing.assert_allclose(up.gamma, 0.99)
    np.testing.assert_allclose(up.gae_lambda, 0.95)
    assert up.decision_interval == 1 and not up.bootstrap_truncation and up.lr_schedule == "constant"
    with pytest.raises(ConfigError, match="decision_interval"):
        load_config(None, ["decision_interval=0"])


def test_rollout_shorter_than_the_prediction_horizon_is_a_config_error():
    """The targets look ``horizon`` decisions ahead inside a segment: a shorter segment is named
    at load time (it used to fail deep in the targets with a broadcasting error)."""
    with pytest.raises(ConfigError, match="'rollout_len' \\(8\\) must exceed 'horizon' \\(10\\)"):
        load_config(None, ["rollout_len=8"])
    with pytest.raises(ConfigError, match="rollout_len"):
        load_config(None, ["rollout_len=10", "horizon=10"])
    with pytest.raises(ConfigError, match="pretrain_rollout_len"):
        load_config(None, ["pretrain_rollout_len=10"])
    # without the counterfactual predictor no pre-training runs, so its segment is not checked
    assert load_config(None, ["pretrain_rollout_len=10", "isi=none", "tp=none", "interactivity=false"])
    assert load_config(None, ["rollout_len=11"]).rollout_len == 11


def test_isi_pretrain_config_follows_the_run():
    from jaxnav.learn.run import isi_pretrain_config

    cfg = load_config(overrides=["isi_pretrain_env_steps=600000", "decision_interval=3", "encoder_motion_inputs=true",
                                 "seed=5"])
    ic = isi_pretrain_config(cfg)
    # 32 environments x 33 decisions of 3 steps = 3,168 steps per iteration -> 189 whole iterations
    assert (ic.num_envs, ic.rollout_len, ic.observe_every, ic.iterations) == (32, 99, 3, 189)
    assert (ic.epochs, ic.lr, ic.lr_schedule, ic.seed, ic.ego_policy) == (8, 2e-3, "cosine", 5, "mixed")
    assert (ic.hidden, ic.encoder, ic.motion_inputs, ic.relative_edges) == (64, "st_gat", True, False)


def test_save_config_is_atomic(tmp_path, monkeypatch):
    """A write that fails part-way leaves the earlier config.yaml whole (eval.py may be reading it)."""
    from jaxnav import config as C

    path = str(tmp_path / "config.yaml")
    first = load_config(overrides=["hidden=16"])
    C.save_config(first, path)
    assert load_config(path) == first

    def broken_dump(data, f, **kw):
        f.write("name: half")
        raise OSError("disk full")

    monkeypatch.setattr(C.yaml, "safe_dump", broken_dump)
    with pytest.raises(OSError, match="disk full"):
        C.save_config(first.replace(hidden=32), path)
    monkeypatch.undo()
    assert load_config(path) == first
    assert os.listdir(tmp_path) == ["config.yaml"]          # no temporary file left behind
