"""Polarisation with relaxation: ṗ = κ∇²p − p/τ (+ γ∇E_s), the flow rule of continuum models
of spreading monolayers whose polarisation decays over a boundary layer √(κτ) from the edge."""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.core.terms import Contribution
from cellmig.physics.flow_rules import DiffusionDurotaxis
from cellmig.physics.terms import FlowTerm


class PolarisationRelaxation(FlowTerm):
    """∫ m p·ψ / τ (m: the reduction's flow measure, as for the other p terms)."""

    def __init__(self, tau, u="u", p="p", measure=None):
        super().__init__(u, p, measure)
        self.tau = float(tau)

    def evaluate(self, s, jacobian):
        out = Contribution()
        F, J, Finv, m, dm = self.measure_at(s)
        p = s.values[self.p]
        out.add("f0", self.p, m[..., None] * p / self.tau)
        if jacobian:
            out.add_g(self.p, self.p, "g0", m / self.tau)
            if self.u:
                out.add_g(self.p, self.u, "g1", np.einsum("cqi,cqkl->cqikl", p / self.tau, dm))
        return out


class Relaxation(DiffusionDurotaxis):
    """ṗ = κ ∇²p − p/τ + γ ∇E_s: polarisation relaxing over the length √(κτ)."""

    plugin_api = 1
    params = DiffusionDurotaxis.params + (
        Param("tau", "s", 600.0, minimum=0.0, exclusive_minimum=True, doc="relaxation time of the polarisation"),
    )

    def terms(self, substrate, u="u", p="p", measure=None):
        return super().terms(substrate, u, p, measure) + [PolarisationRelaxation(self.tau, u, p, measure)]
