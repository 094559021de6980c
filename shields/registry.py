"""The formulation registry, in one place: ``ShieldConfig.formulation`` names one of :data:`FORMULATIONS`.

A formulation turns the filter's pair distances into the QP's rows (:class:`shields.formulations.Formulation`);
the registry sits above the base module and every formulation, so none of them imports another's module.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from shields.formulations import EnvelopeFormulation, Formulation
from shields.paper import PaperFormulation
from shields.sampled import SampledFormulation

if TYPE_CHECKING:
    from shields.ncbf import NCBFFilter

__all__ = ["FORMULATIONS", "make_formulation"]

FORMULATIONS: dict[str, Callable[[Any], Formulation]] = {
    "sampled": SampledFormulation,
    "envelope": EnvelopeFormulation,
    "paper": PaperFormulation,
}
"""Formulation name -> its class (called with the filter)."""


def make_formulation(name: str, filt: NCBFFilter) -> Formulation:
    """The formulation ``name`` for ``filt``, or ``ValueError`` naming the valid ones."""
    if name not in FORMULATIONS:
        raise ValueError(f"formulation: unknown {name!r}; valid: {sorted(FORMULATIONS)}")
    return FORMULATIONS[name](filt)
