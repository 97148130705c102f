"""Immutable pytree dataclasses for the simulator's params and state, without flax.

``@dataclass`` makes a frozen :mod:`dataclasses` class whose every field is a pytree leaf (as
``flax.struct.dataclass`` does with its default ``pytree_node=True``), registered with
:func:`jax.tree_util.register_dataclass` so key paths are the field names, and adds
``replace(**changes)``. The simulator uses it so that ``import jaxnav.sim`` needs only jax and
numpy.
"""

from __future__ import annotations

import dataclasses

import jax


def _replace(self, **changes):
    """A copy with ``changes`` applied (``dataclasses.replace``)."""
    return dataclasses.replace(self, **changes)


def dataclass(cls):
    """Decorate ``cls`` as a frozen dataclass that is a pytree (all fields are leaves)."""
    data_cls = dataclasses.dataclass(frozen=True)(cls)
    fields = [f.name for f in dataclasses.fields(data_cls)]
    jax.tree_util.register_dataclass(data_cls, data_fields=fields, meta_fields=[])
    data_cls.replace = _replace
    return data_cls
