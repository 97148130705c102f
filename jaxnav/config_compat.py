"""The one place that reads configurations written in older forms.

* **Flat keys.** A flat config is one mapping (``lr_policy: 1e-3``, ``env: {...}``,
  ``encoder: st_gat``); the current form is sections (``ppo: {lr_policy: 1e-3}``, ``world: {env:
  {...}}``, ``encoder: {kind: st_gat}``). :data:`FLAT_KEYS` maps every old name to its section
  and key. A YAML file or ``key=value`` override that uses one still loads, with a
  :class:`FlatKeyWarning` naming the new spelling; a run directory's saved ``config.yaml`` loads
  silently (it was written by jaxnav, not by the user).
* **Per-step discounts.** Configs before the discount was stated per second had ``gamma`` and
  ``gae_lambda`` per 0.1 s step, one decision per step, no truncation bootstrap and constant
  schedules: :func:`upgrade_legacy` turns them into today's keys with the same meaning.
* **Keys added later** get the value that reproduces what runs written before them did
  (:data:`ADDED_KEYS`).
"""

from __future__ import annotations

import warnings

from jaxnav.sim.layout import DT


class FlatKeyWarning(FutureWarning):
    """A config key was given by its old flat name; its sectioned name is in the message."""


SECTIONS = ("run", "method", "world", "encoder", "policy", "ppo", "auxiliary", "counterfactual",
            "inference_pretrain", "distill")

# old flat name -> (section, key)
FLAT_KEYS: dict[str, tuple[str, str]] = {
    **{k: ("run", k) for k in ("name", "seed", "num_seeds", "devices", "updates_per_chunk", "run_dir",
                               "eval_episodes")},
    **{k: ("method", k) for k in ("algo", "isi", "tp", "interactivity")},
    **{k: ("world", k) for k in ("layout", "n_vehicles", "n_pedestrians", "env")},
    "train_p_aggressive_spread": ("world", "p_aggressive_spread"),
    "encoder": ("encoder", "kind"),
    "hidden": ("encoder", "hidden"),
    "encoder_motion_inputs": ("encoder", "motion_inputs"),
    "encoder_relative_edges": ("encoder", "relative_edges"),
    "policy_input": ("policy", "input"),
    "decision_interval": ("policy", "decision_interval"),
    **{k: ("ppo", k) for k in ("total_env_steps", "num_envs", "rollout_len", "update_epochs", "num_minibatches",
                               "gamma_per_s", "gae_lambda_per_s", "bootstrap_truncation", "clip_eps", "vf_coef",
                               "max_grad_norm", "lr_policy", "lr_value", "lr_schedule", "ent_coef",
                               "ent_schedule", "ent_coef_end")},
    "horizon": ("auxiliary", "horizon"),
    "lr_aux": ("auxiliary", "lr"),
    "aux_epochs": ("auxiliary", "epochs"),
    "coupled_aux_weight": ("auxiliary", "coupled_weight"),
    "tp_loss_weight": ("auxiliary", "tp_loss_weight"),
    "pretrain_env_steps": ("counterfactual", "env_steps"),
    "pretrain_num_envs": ("counterfactual", "num_envs"),
    "pretrain_rollout_len": ("counterfactual", "rollout_len"),
    "pretrain_epochs": ("counterfactual", "epochs"),
    "isi_pretrain_env_steps": ("inference_pretrain", "env_steps"),
    "isi_pretrain_num_envs": ("inference_pretrain", "num_envs"),
    "isi_pretrain_rollout_len": ("inference_pretrain", "rollout_len"),
    "isi_pretrain_epochs": ("inference_pretrain", "epochs"),
    "isi_pretrain_lr": ("inference_pretrain", "lr"),
    "isi_pretrain_from": ("inference_pretrain", "from_run"),
}
SECTIONED = {v: k for k, v in FLAT_KEYS.items()}          # (section, key) -> old flat name

# per-step keys of the oldest configs and what replaced them
RENAMED = {"gamma": "gamma_per_s", "gae_lambda": "gae_lambda_per_s"}
# what those versions did, whatever today's defaults are
LEGACY_VALUES = {"decision_interval": 1, "bootstrap_truncation": False, "ent_schedule": "constant",
                 "ent_coef_end": 0.0, "lr_schedule": "constant"}
# keys added later, with the value that reproduces what runs written before them did
ADDED_KEYS = {"policy_input": "flat"}


def is_flat_key(key: str, value) -> bool:
    """Whether top-level ``key`` (with ``value``) is an old flat name rather than a section
    (``encoder`` is both: a string is the old kind, a mapping the section)."""
    if key == "encoder":
        return not isinstance(value, dict)
    return key in FLAT_KEYS


def upgrade_legacy(flat: dict) -> dict:
    """An old flat mapping (per-step ``gamma`` / ``gae_lambda``, no ``policy_input``) in today's
    flat names with the same meaning."""
    d = dict(flat)
    for k, v in ADDED_KEYS.items():
        d.setdefault(k, v)
    if not any(old in d for old in RENAMED):
        return d
    for old, new in RENAMED.items():
        if old in d:
            d[new] = float(d.pop(old)) ** (1.0 / DT)
    for k, v in LEGACY_VALUES.items():
        d.setdefault(k, v)
    return d


def sectioned(data: dict, *, saved_run: bool = False, where: str = "config") -> dict:
    """``data`` (sections, old flat keys, or a mix) as sections only.

    Old flat keys move to their section; with ``saved_run`` (a run directory's ``config.yaml``)
    the per-step discounts and later-added keys are upgraded too (:func:`upgrade_legacy`) and
    nothing is said; otherwise each flat key raises a :class:`FlatKeyWarning` naming its new
    spelling (``where`` names the source). The per-step ``gamma`` / ``gae_lambda`` of a user's
    config stay as they are, so validation can say what replaced them. Unknown keys pass
    through for validation to name."""
    flat = {k: v for k, v in data.items() if is_flat_key(k, v) or (saved_run and k in RENAMED)}
    if not flat:
        return dict(data)
    if saved_run:
        flat = upgrade_legacy(flat)
    else:
        names = ", ".join(f"{k} -> {'.'.join(FLAT_KEYS[k])}" for k in flat)
        warnings.warn(f"{where}: flat config keys are deprecated, use the sectioned names ({names})",
                      FlatKeyWarning, stacklevel=3)
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items() if k not in flat and k not in RENAMED}
    for k, v in flat.items():
        if k not in FLAT_KEYS:
            out[k] = v                      # validation names it
            continue
        section, key = FLAT_KEYS[k]
        sec = out.setdefault(section, {})
        if not isinstance(sec, dict):
            out[section] = sec = {}
        if key == "env" and isinstance(v, dict):
            sec["env"] = {**sec.get("env", {}), **v}
        else:
            sec[key] = v
    return out


def dotted(key: str, value=None) -> tuple[str, ...]:
    """An override's key (with its value) as a path: ``"ppo.lr_policy"`` -> ``("ppo",
    "lr_policy")``; an old flat name -> its section path (``"lr_policy"`` -> ``("ppo",
    "lr_policy")``, ``"env.p_aggressive"`` -> ``("world", "env", "p_aggressive")``, ``"encoder"``
    with a kind -> ``("encoder", "kind")``), with a :class:`FlatKeyWarning`."""
    parts = tuple(key.split("."))
    if parts[0] in SECTIONS and (len(parts) > 1 or not is_flat_key(key, value)):
        return parts
    if parts[0] in FLAT_KEYS:
        new = FLAT_KEYS[parts[0]] + parts[1:]
        warnings.warn(f"override {key!r}: flat config keys are deprecated, use {'.'.join(new)!r}",
                      FlatKeyWarning, stacklevel=3)
        return new
    return parts
