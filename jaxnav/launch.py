"""Starting ``jax.distributed`` for a multi-process run, before anything touches JAX's backend.

``import jaxnav`` calls :func:`initialize_from_env` first thing (some dependencies create JAX
arrays when imported, after which ``jax.distributed.initialize`` is refused), so setting the
environment variables below is all a launcher has to do:

* ``JAXNAV_COORDINATOR`` (host:port of process 0), ``JAXNAV_NUM_PROCESSES``,
  ``JAXNAV_PROCESS_ID`` — or JAX's own ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``,
  ``JAX_PROCESS_ID``;
* ``JAXNAV_DISTRIBUTED=auto`` — let JAX detect the cluster (SLURM, Open MPI, TPU pods).

Nothing set: a single process, nothing happens. Only ``jax`` and ``os`` are imported here.
"""

from __future__ import annotations

import os

_ENV_VARS = (("JAXNAV_COORDINATOR", "JAX_COORDINATOR_ADDRESS"), ("JAXNAV_NUM_PROCESSES", "JAX_NUM_PROCESSES"),
             ("JAXNAV_PROCESS_ID", "JAX_PROCESS_ID"))


def _env(names):
    for n in names:
        if os.environ.get(n):
            return os.environ[n]
    return None


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, auto: bool = False) -> bool:
    """Start ``jax.distributed``; returns whether this is a multi-process run.

    ``coordinator`` (host:port), ``num_processes`` and ``process_id`` default to the
    environment variables of the module doc; ``auto`` (or ``JAXNAV_DISTRIBUTED=auto``) lets JAX
    detect the cluster instead. With neither, nothing happens (one process). On CPU the
    cross-process collectives use gloo. Must run before any other JAX work (``import jaxnav``
    does it); calling it again is harmless."""
    import jax

    coordinator = coordinator or _env(_ENV_VARS[0])
    num = num_processes if num_processes is not None else _env(_ENV_VARS[1])
    pid = process_id if process_id is not None else _env(_ENV_VARS[2])
    auto = auto or os.environ.get("JAXNAV_DISTRIBUTED", "") == "auto"
    if coordinator is None and not auto:
        return False
    if _started():
        return True
    if coordinator is not None and (num is None or pid is None):
        raise ValueError("a multi-process run needs the coordinator address, the number of processes and this "
                         "process's id (JAXNAV_COORDINATOR, JAXNAV_NUM_PROCESSES, JAXNAV_PROCESS_ID)")
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except Exception:       # a jaxlib without gloo: only the accelerators' collectives are there
        pass
    if coordinator is None:
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(coordinator, num_processes=int(num), process_id=int(pid))
    return True


def _started() -> bool:
    from jax._src import distributed

    return distributed.global_state.client is not None


def initialize_from_env() -> bool:
    """:func:`initialize` from the environment only (what ``import jaxnav`` runs)."""
    return initialize()
