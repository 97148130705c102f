"""Live loggers: a run's metrics rows, chunk by chunk, in TensorBoard or Weights & Biases too.

``run.loggers`` lists where the metrics go: ``csv`` (always on: the run writes ``metrics.csv``
itself), ``tensorboard`` (event files in ``<run_dir>/tensorboard/``, written with tensorboardX;
``pip install 'jaxnav[tensorboard]'``) and ``wandb`` (W&B under ``<run_dir>/wandb/``, offline
unless ``WANDB_MODE`` says otherwise; ``pip install 'jaxnav[wandb]'``). Each logger is
opened with the run directory, the run's config and the update it resumes from, gets each
chunk's new rows (those appended to ``metrics.csv``) as soon as the chunk is saved, and is
closed when training ends or stops.

Scalars (:func:`scalar_name`): ``train/<column>`` for what the rollouts measured
(:data:`ROLLOUT_COLUMNS`, ``completion_rate_seed<k>``), ``loss/<name>`` for what the update
computed: ``<name>_loss`` columns without the suffix (``loss/pg``, ``loss/value``,
``loss/isi``, ``loss/tp``, ...), the others as they are (``loss/entropy``, ``loss/approx_kl``,
``loss/clip_frac``, ``loss/ent_coef``, ``loss/trait_acc``, ``loss/ade``, ...). The step of
every scalar is the row's ``env_steps`` (simulator steps per seed); ``update`` and
``env_steps`` themselves are not logged. The config, flattened to dotted keys, is the run's
hyperparameters (TensorBoard: an HParams entry and a ``config`` text table; W&B: ``config=``).

An evaluation (``train.py``'s closing one) is logged once per checkpoint and scenario count
(:func:`log_evaluation`): ``eval/<metric>`` (``eval/p=<p>/<metric>`` for several worlds) at the
run's last step, for each metric the evaluation gives the method (its ``<metric>_mean`` columns).

No step is logged twice: ``<run_dir>/loggers.json`` records, per logger, the update it has
logged through (and the W&B run's id). A resumed run logs only the rows after both that update
and the checkpoint it resumes from; a logger first asked for on a resumed run starts there
(earlier rows stay in ``metrics.csv`` only). TensorBoard gets a new event file per process in
the same directory; W&B, online, reopens the run's id with ``resume="allow"``, and offline
writes one W&B run per process in the run's group (:class:`WandbLogger`).
"""

from __future__ import annotations

import importlib
import json
import os
import secrets

from jaxnav.config import LOGGER_NAMES, ConfigError
from jaxnav.files import atomic_write

#: logger -> (the module it needs, the install extra that brings it)
PACKAGES = {"tensorboard": ("tensorboardX", "tensorboard"), "wandb": ("wandb", "wandb")}
STATE_FILE = "loggers.json"
STEP = "env_steps"                  # the metrics.csv column that is every scalar's step
#: metrics.csv columns that the rollouts measured (``train/<column>``; so does ``completion_rate_seed<k>``)
ROLLOUT_COLUMNS = frozenset({"completion_rate", "collision_rate", "timeout_rate", "episodes", "goals", "collisions",
                             "timeouts", "reward_per_step", "value_mean", "interactivity_mean", "rollout_trait_acc",
                             "rollout_intention_acc"})


def scalar_name(column: str) -> str | None:
    """The scalar a ``metrics.csv`` column is logged as (``None``: the step columns)."""
    if column in ("update", STEP):
        return None
    if column in ROLLOUT_COLUMNS or column.startswith("completion_rate_seed"):
        return f"train/{column}"
    return f"loss/{column[:-len('_loss')] if column.endswith('_loss') else column}"


def scalars(row: dict) -> dict:
    """A metrics row as ``{scalar name: float}``."""
    return {name: float(v) for k, v in row.items() if (name := scalar_name(k)) is not None}


def flat_config(config: dict, prefix: str = "") -> dict:
    """A sectioned config mapping as dotted keys (``world.env`` field by field)."""
    out = {}
    for k, v in config.items():
        if isinstance(v, dict):
            out.update(flat_config(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def check_available(names) -> None:
    """A ``ConfigError`` naming the install extra when a logger of ``names`` lacks its package."""
    for name in names:
        if name in PACKAGES:
            module, extra = PACKAGES[name]
            try:
                importlib.import_module(module)
            except ImportError as e:
                raise ConfigError(f"config key 'run.loggers' asks for {name}, which needs the package {module} "
                                  f"({e}); install it with: pip install 'jaxnav[{extra}]'") from None


def _read_state(run_dir: str) -> dict:
    path = os.path.join(run_dir, STATE_FILE)
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f)


def _logged(state: dict, tag: str) -> bool:
    """Whether a logger's saved ``state`` records values tagged ``tag``."""
    return tag in state.get("logged_values", [])


def _update_state(run_dir: str, name: str, state: dict) -> None:
    data = _read_state(run_dir)
    data[name] = state
    with atomic_write(os.path.join(run_dir, STATE_FILE)) as f:
        json.dump(data, f, indent=1, sort_keys=True)


class Logger:
    """One live logger: :meth:`open`, then :meth:`log` per chunk, then :meth:`close`. Subclasses
    write (``_start``, ``_write``, ``_flush``, ``_stop``); this class keeps them from writing a
    step twice."""

    name = ""

    def open(self, run_dir: str, config: dict, resume_step: int) -> None:
        """Start logging the run in ``run_dir`` (``config``: its sectioned mapping) that goes on
        after update ``resume_step`` (0: a fresh run)."""
        self.run_dir = run_dir
        saved = _read_state(run_dir).get(self.name)
        self.state = dict(saved or {})
        self.state["logged_through"] = max(int(resume_step), int(self.state.get("logged_through", 0)))
        self._start(config, first=saved is None)
        _update_state(run_dir, self.name, self.state)

    def log(self, rows: list[dict]) -> None:
        """Log the metrics rows whose update is after every one logged before."""
        new = [r for r in rows if int(r["update"]) > self.state["logged_through"]]
        if not new:
            return
        for r in new:
            self._write(int(r[STEP]), scalars(r))
        self._flush()
        self.state["logged_through"] = int(new[-1]["update"])
        _update_state(self.run_dir, self.name, self.state)

    def log_values(self, step: int, values: dict, tag: str) -> None:
        """Log ``values`` (``{scalar name: float}``) at ``step`` unless values tagged ``tag``
        were logged before (an evaluation, say)."""
        if _logged(self.state, tag):
            return
        self._write(int(step), values)
        self._flush()
        self.state.setdefault("logged_values", []).append(tag)
        _update_state(self.run_dir, self.name, self.state)

    def close(self) -> None:
        self._stop()

    def _start(self, config: dict, first: bool) -> None:
        raise NotImplementedError

    def _write(self, step: int, values: dict) -> None:
        raise NotImplementedError

    def _flush(self) -> None:
        pass

    def _stop(self) -> None:
        pass


class TensorBoardLogger(Logger):
    """Scalars in ``<run_dir>/tensorboard/`` through tensorboardX; the config as HParams and a
    text table when this logger first writes there."""

    name = "tensorboard"

    def _start(self, config: dict, first: bool) -> None:
        from tensorboardX import SummaryWriter
        from tensorboardX.summary import hparams

        # a name of its own even when two processes start within one second
        self.writer = SummaryWriter(os.path.join(self.run_dir, "tensorboard"),
                                    filename_suffix=f".{secrets.token_hex(4)}")
        if first:
            flat = {k: ",".join(v) if isinstance(v, (list, tuple)) else v for k, v in flat_config(config).items()}
            for summary in hparams(flat, {"train/completion_rate": 0.0, "train/collision_rate": 0.0}):
                self.writer.file_writer.add_summary(summary)
            table = "\n".join(["| key | value |", "|---|---|", *(f"| {k} | {v} |" for k, v in flat.items())])
            self.writer.add_text("config", table, 0)
            self.writer.flush()

    def _write(self, step: int, values: dict) -> None:
        for tag, v in values.items():
            self.writer.add_scalar(tag, v, step)

    def _flush(self) -> None:
        self.writer.flush()

    def _stop(self) -> None:
        self.writer.close()


class WandbLogger(Logger):
    """A W&B run in ``<run_dir>/wandb/``, project ``$WANDB_PROJECT`` (default ``jaxnav``), named
    and grouped by ``run.name``, with an id kept per run directory in ``loggers.json``. Online
    (``WANDB_MODE=online``) a resumed run reopens that id with ``resume="allow"``; offline (the
    default: W&B cannot resume an offline run) each process that trains the run writes its own
    W&B run, ``<id>`` first and ``<id>-u<update>`` for one that goes on after that update."""

    name = "wandb"

    def _start(self, config: dict, first: bool) -> None:
        import wandb

        self.state.setdefault("id", secrets.token_hex(8))
        mode = os.environ.get("WANDB_MODE", "offline")
        after = self.state["logged_through"]
        if mode in ("offline", "dryrun"):
            kwargs = {"mode": "offline", "id": self.state["id"] if not after else f"{self.state['id']}-u{after}"}
        else:
            kwargs = {"id": self.state["id"], "resume": "allow"}
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "jaxnav"), name=config["run"]["name"],
                              group=config["run"]["name"], dir=self.run_dir, config=flat_config(config),
                              allow_val_change=True, reinit="create_new", settings=wandb.Settings(console="off"),
                              **kwargs)

    def _write(self, step: int, values: dict) -> None:
        self.run.log(values, step=step)

    def _stop(self) -> None:
        self.run.finish()


LOGGERS = {"tensorboard": TensorBoardLogger, "wandb": WandbLogger}
assert set(LOGGERS) | {"csv"} == set(LOGGER_NAMES)


class Loggers(Logger):
    """The live loggers of ``names`` (``csv`` aside: the run writes ``metrics.csv``) as one."""

    def __init__(self, names):
        self.members = [LOGGERS[n]() for n in names if n in LOGGERS]
        self.opened: list[Logger] = []

    def open(self, run_dir: str, config: dict, resume_step: int) -> None:
        try:
            for m in self.members:
                m.open(run_dir, config, resume_step)
                self.opened.append(m)
        except BaseException:
            self.close()
            raise

    def log(self, rows: list[dict]) -> None:
        for m in self.opened:
            m.log(rows)

    def close(self) -> None:
        while self.opened:
            self.opened.pop().close()


def eval_scalars(rows: list[dict]) -> dict:
    """An evaluation table's rows (:class:`jaxnav.evaluate.EvalTable`) as ``{scalar name: float}``:
    ``eval/<metric>`` from each ``<metric>_mean`` that is not ``None``, under ``eval/p=<p>/`` when
    the rows cover several p(Aggressive)."""
    several = len({r["p_aggressive"] for r in rows}) > 1
    out = {}
    for r in rows:
        prefix = f"eval/p={r['p_aggressive']:g}/" if several else "eval/"
        out.update({prefix + k[:-len("_mean")]: float(v) for k, v in r.items() if k.endswith("_mean") and v is not None})
    return out


def log_evaluation(names, run_dir: str, config: dict, update: int, step: int, values: dict, tag: str) -> None:
    """Log an evaluation's ``values`` (:func:`eval_scalars`) of the run in ``run_dir`` at ``step``
    (its ``env_steps``) to the live loggers of ``names``, once per ``tag`` (e.g. the checkpoint
    and the scenario count); ``update``: the run's last update (nothing of the training is
    logged again)."""
    saved = _read_state(run_dir)
    group = Loggers([n for n in names if not _logged(saved.get(n, {}), tag)])   # a logged one is not opened
    if not group.members:
        return
    group.open(run_dir, config, update)
    try:
        for m in group.opened:
            m.log_values(step, values, tag)
    finally:
        group.close()
