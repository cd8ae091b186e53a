"""The material-law interface: Ψ(F), P = ∂Ψ/∂F and A = ∂²Ψ/∂F∂F on batches of 3×3 F.

Shapes: F (n, 3, 3); energy (n,); stress P (n, 3, 3); tangent A (n, 3, 3, 3, 3) with
A[:, i, J, k, L] = ∂P_iJ/∂F_kL. A law written once on the full 3×3 F serves every
kinematic reduction (strip, membrane, solid), which embeds its reduced F and applies
the chain rule.

What comes next in the paper fits without changing this interface:
- viscoelastic laws declare `internal_variables` (name -> shape per quadrature point)
  and read the committed values from `internal` with the step `dt`; `evaluate` returns
  the trial values in `new_internal`, which the assembler commits after each accepted
  step and checkpoints write. With dt = 0 the internal variables must not evolve: that is
  how outputs (σ in history.csv, profile.csv, the VTK series) get the stress of the
  committed state;
- active laws are laws like the others: an active tension is a term of the energy
  (e.g. T_a times the basal area ratio; docs/plugins.md), no separate interface.

A law may also be given by its energy alone: `cellmig.materials.energy.EnergyLaw` derives P
and A (and the consistent tangent through an internal-variable update) by automatic
differentiation; docs/plugins.md leads with that route.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MaterialResponse:
    P: np.ndarray                     # (n, 3, 3)
    A: np.ndarray | None              # (n, 3, 3, 3, 3) or None when not asked for
    new_internal: dict = field(default_factory=dict)
    # optional: G with A_iJkL = δ_ik G_JL, (3, 3) if the same at every point else (n, 3, 3),
    # for a law that knows its tangent has that form (neo-Hookean: μ I); the solid then
    # assembles it as a scaled Laplacian (and once only where it does not vary). A stays valid.
    A_compact: np.ndarray | None = None


class MaterialLaw:
    params = ()
    incompressible = True
    internal_variables: dict[str, tuple[int, ...]] = {}

    def energy(self, F: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def stress(self, F: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def tangent(self, F: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def evaluate(self, F: np.ndarray, tangent: bool, internal: dict | None = None, dt: float = 0.0) -> MaterialResponse:
        """P (and A) at F; laws with internal variables override this."""
        return MaterialResponse(self.stress(F), self.tangent(F) if tangent else None)
