"""The compared methods as one table: what each one's networks read, share and optimise.

A method is three config values: ``isi`` (a row of :data:`ISI_VARIANTS`), ``tp`` (none, weighted
or equal trajectory prediction) and ``interactivity`` (the frozen counterfactual predictor and
the interactivity scores). :func:`method_spec` resolves them into one frozen
:class:`MethodSpec`, from which config validation (:mod:`jaxnav.config`), network building
(:func:`jaxnav.learn.variants.build_networks`), acting (:mod:`jaxnav.learn.rollout`), the trainer
and the evaluation all read. Nobody else tests ``isi`` letters.

======  ================  ===============  ========  =====================================
isi     policy reads      policy reads     encoder   optimisers
        (training)        (test)
======  ================  ===============  ========  =====================================
none    obs               obs              --        actor | critic
a       GT states         inferred         separate  actor | critic | aux (own CE + TP step)
b       GT states         inferred         shared    actor | critic | aux (PPO + CE + TP)
c       inferred          inferred         separate  actor | critic | aux (own CE + TP step)
d       inferred          inferred         shared    actor | critic | aux (PPO + CE + TP)
e       GT states         inferred         shared    one optimiser on PPO + w·(CE + TP)
gt      GT states         GT states        --        actor | critic (| aux for TP)
======  ================  ===============  ========  =====================================

"Shared" means the policy's input includes the ego row's embedding from the auxiliary graph
encoder, so policy gradients reach that encoder; "separate" means the encoder serves only the
auxiliary heads and the policy keeps its own LSTM. Inferred states enter the policy as
probabilities with ``stop_gradient``. ``w`` is the config's ``auxiliary.coupled_weight`` (0.1).

Adding a method: one row here (for new wiring), one YAML in ``configs/variants/`` and a cell in
``studies/paper.yaml`` (``docs/extending.md``).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

StateSource = Literal["gt", "inferred", "none"]


@dataclasses.dataclass(frozen=True)
class IsiVariant:
    """One row of the internal-state-inference table (an ``isi`` config value).

    Attributes:
      label: the paper's name of the variant (``"ISI(a)"``; empty for Base).
      train_states / test_states: which internal states the policy reads while training and at
        test time: ``"gt"`` (one-hot true states), ``"inferred"`` (the ISI head's probabilities) or
        ``"none"``.
      isi_head: the method has an internal-state inference head (and so an auxiliary encoder).
      shared_encoder: the policy reads the auxiliary encoder's ego embedding (policy gradients
        reach the encoder, and the supervised losses join the policy loss).
      joint_optimiser: one optimiser over all parameters on the coupled loss
        ``PPO + coupled_aux_weight * (CE + TP)`` instead of one per group.
    """

    label: str
    train_states: StateSource
    test_states: StateSource
    isi_head: bool
    shared_encoder: bool = False
    joint_optimiser: bool = False


ISI_VARIANTS: dict[str, IsiVariant] = {
    "none": IsiVariant("", "none", "none", isi_head=False),
    "a": IsiVariant("ISI(a)", "gt", "inferred", isi_head=True),
    "b": IsiVariant("ISI(b)", "gt", "inferred", isi_head=True, shared_encoder=True),
    "c": IsiVariant("ISI(c)", "inferred", "inferred", isi_head=True),
    "d": IsiVariant("ISI(d)", "inferred", "inferred", isi_head=True, shared_encoder=True),
    "e": IsiVariant("ISI(e)", "gt", "inferred", isi_head=True, shared_encoder=True, joint_optimiser=True),
    "gt": IsiVariant("ISI(GT)", "gt", "gt", isi_head=False),
}
TP_MODES = ("none", "weighted", "equal")


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """The resolved wiring of one method (an ISI row plus the TP and interactivity choices).

    Attributes:
      isi: the :class:`IsiVariant` row.
      tp: ``"none"``, ``"weighted"`` (TP loss weighted by interactivity) or ``"equal"``.
      counterfactual: the frozen w/o-ego predictor exists and the policy reads interactivity.
      aux_weight: weight of the supervised losses where they join the policy loss (1.0, or the
        config's ``auxiliary.coupled_weight`` for a joint optimiser).
    """

    isi: IsiVariant
    tp: str
    counterfactual: bool
    aux_weight: float = 1.0

    @property
    def isi_head(self) -> bool:
        return self.isi.isi_head

    @property
    def tp_head(self) -> bool:
        return self.tp != "none"

    @property
    def aux_encoder(self) -> bool:
        """An auxiliary graph encoder exists (for the ISI head and/or the with-ego TP head)."""
        return self.isi.isi_head or self.tp_head

    @property
    def shared_encoder(self) -> bool:
        return self.isi.shared_encoder

    @property
    def separate_aux_update(self) -> bool:
        """The supervised losses train the auxiliary params in their own step (not shared)."""
        return self.aux_encoder and not self.shared_encoder

    @property
    def policy_sees_states(self) -> bool:
        return self.isi.train_states != "none"

    def states(self, phase: str) -> StateSource:
        """Which internal states the policy reads in ``phase`` (``"train"`` or ``"test"``)."""
        if phase not in ("train", "test"):
            raise ValueError(f"phase must be 'train' or 'test', got {phase!r}")
        return self.isi.train_states if phase == "train" else self.isi.test_states

    @property
    def optimiser_groups(self) -> tuple[str, ...]:
        """Param groups the policy step updates: ``("all",)`` for a joint optimiser, else the
        actor and critic, plus the auxiliary params when the encoder is shared."""
        if self.isi.joint_optimiser:
            return ("all",)
        return ("actor", "critic") + (("aux",) if self.shared_encoder else ())

    @property
    def label(self) -> str:
        """The paper's name, e.g. ``"Base+ISI(a)+TP+IS"``."""
        parts = ["Base"] + ([self.isi.label] if self.isi.label else [])
        if self.tp_head:
            parts.append("TP" if self.tp == "weighted" else "TP(E)")
        if self.counterfactual:
            parts.append("IS")
        return "+".join(parts)


def method_spec(isi: str, tp: str, interactivity: bool, coupled_aux_weight: float = 0.1) -> MethodSpec:
    """Resolve the three method config values into a :class:`MethodSpec`."""
    if isi not in ISI_VARIANTS:
        raise ValueError(f"unknown isi variant {isi!r}; choose one of {list(ISI_VARIANTS)}")
    if tp not in TP_MODES:
        raise ValueError(f"unknown tp mode {tp!r}; choose one of {list(TP_MODES)}")
    row = ISI_VARIANTS[isi]
    return MethodSpec(isi=row, tp=tp, counterfactual=bool(interactivity),
                      aux_weight=float(coupled_aux_weight) if row.joint_optimiser else 1.0)
