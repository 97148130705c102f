"""Training over a device mesh, on one host or many (``jax.distributed``).

A run's batch is laid out on a 1-D :class:`jax.sharding.Mesh` with axis :data:`AXIS` over
``cfg.run.devices`` devices (``"all"``: every device of every process), in one of two ways:

* ``seeds`` — when ``num_seeds`` is a multiple of the device count, each device trains its own
  seeds (the runner's leading seed axis is sharded; nothing is communicated);
* ``envs`` — otherwise the ``num_envs`` environments of every seed are split over the devices
  (the runner's environment axis is sharded, parameters and optimiser states replicated).
  The update is the same program as on one device — losses are means over the whole batch —
  so XLA's partitioner inserts the all-reduces: N devices with B/N environments each compute
  the update one device computes with B (tests check the parameters agree to float tolerance).

One device (or ``devices: 1``) is the plain single-device program, unchanged. A batch that does
not divide over the devices is a :class:`~jaxnav.config.ConfigError` before anything compiles.

Several hosts: ``import jaxnav`` starts ``jax.distributed`` from ``JAXNAV_COORDINATOR`` /
``JAXNAV_NUM_PROCESSES`` / ``JAXNAV_PROCESS_ID`` (or JAX's ``JAX_COORDINATOR_ADDRESS``,
``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``), or with ``JAXNAV_DISTRIBUTED=auto`` from what JAX
detects (SLURM, Open MPI); see :mod:`jaxnav.launch`. Every process runs the same
program on its local devices; :func:`is_main` (process 0) writes metrics, progress and
checkpoints; :func:`to_host` gathers a sharded tree to every host; :func:`place` puts a host
tree (e.g. a restored checkpoint) back on the mesh.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from jaxnav import launch

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "devices"
MODES = ("single", "seeds", "envs")

def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, auto: bool = False) -> bool:
    """See :func:`jaxnav.launch.initialize` (``import jaxnav`` already ran it from the
    environment; call it yourself only before anything touched JAX's backend)."""
    return launch.initialize(coordinator, num_processes, process_id, auto)


def is_main() -> bool:
    """Whether this process writes files and progress (process 0)."""
    return jax.process_index() == 0


def device_count(devices: str) -> int:
    """How many devices ``devices`` (``"all"`` or a positive integer, as a string) means here;
    a ``ValueError`` naming the available count if there are not that many."""
    available = len(jax.devices())
    if str(devices) == "all":
        return available
    n = int(devices)
    if n < 1 or n > available:
        raise ValueError(f"devices: {devices} asked for, {available} available "
                         f"({jax.devices()[0].platform}, {jax.process_count()} process(es))")
    if jax.process_count() > 1 and n != available:
        raise ValueError(f"devices: {devices}: a multi-process run uses every device ({available}); "
                         f"set devices: all")
    return n


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where a run's batch lives. ``mode`` is one of :data:`MODES`; ``mesh`` is ``None`` for
    ``single``."""

    mode: str
    devices: int
    mesh: Mesh | None = None

    def runner_shardings(self, runner):
        """``NamedSharding`` pytree for a seed-stacked runner (its ``env`` field holds the
        ``[S, B, ...]`` environments); ``None`` for one device."""
        if self.mesh is None:
            return None
        if self.mode == "seeds":
            return jax.tree.map(lambda _: NamedSharding(self.mesh, P(AXIS)), runner)
        shard_envs = NamedSharding(self.mesh, P(None, AXIS))
        replicated = NamedSharding(self.mesh, P())
        return runner.replace(**{f.name: jax.tree.map(lambda _: shard_envs if f.name == "env" else replicated,
                                                      getattr(runner, f.name))
                                 for f in dataclasses.fields(runner)})

    def replicated(self, tree):
        if self.mesh is None:
            return None
        return jax.tree.map(lambda _: NamedSharding(self.mesh, P()), tree)

    def metrics_shardings(self, metrics):
        """Per-seed chunk metrics ``[S, K]``: sharded over seeds in ``seeds`` mode, else replicated."""
        if self.mesh is None:
            return None
        spec = P(AXIS) if self.mode == "seeds" else P()
        return jax.tree.map(lambda _: NamedSharding(self.mesh, spec), metrics)


def make_mesh(n: int) -> Mesh:
    """A 1-D mesh (axis :data:`AXIS`) of the first ``n`` devices, with automatic (GSPMD)
    partitioning: the computation is written for the whole batch and XLA splits it."""
    return jax.make_mesh((n,), (AXIS,), axis_types=(jax.sharding.AxisType.Auto,), devices=jax.devices()[:n])


def plan(num_seeds: int, num_envs: int, devices: str = "all") -> Placement:
    """The :class:`Placement` of ``num_seeds`` x ``num_envs`` on ``devices``: one device; each
    device its seeds when ``num_seeds`` divides over them; else the environments split over
    them. Raises ``ValueError`` (before any compiling) when neither divides."""
    n = device_count(devices)
    if n == 1:
        return Placement("single", 1)
    mesh = make_mesh(n)
    if num_seeds % n == 0:
        return Placement("seeds", n, mesh)
    if num_envs % n == 0:
        return Placement("envs", n, mesh)
    raise ValueError(f"neither num_seeds ({num_seeds}) nor num_envs ({num_envs}) divides over the {n} devices: "
                     f"make num_envs a multiple of {n} (or num_seeds, to train one seed group per device), "
                     f"or set devices to a divisor")


def to_host(tree) -> Any:
    """A (possibly sharded, possibly multi-process) tree as numpy arrays on every process.
    Arrays this process holds whole (its own local arrays, or replicated ones) are copied as
    they are; only arrays with shards on other processes are gathered."""
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, tree)
    from jax.experimental import multihost_utils

    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(get, tree)


def place(tree, shardings):
    """Host arrays ``tree`` onto the mesh as ``shardings`` say (each process supplies its own
    shards); ``shardings=None``: plain device arrays."""
    import jax.numpy as jnp

    if shardings is None:
        return jax.tree.map(jnp.asarray, tree)

    def put(x, s):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree.map(put, tree, shardings)


def barrier(name: str) -> None:
    """Wait until every process reaches ``name`` (nothing to wait for with one process)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
