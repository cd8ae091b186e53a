"""Polarisation flow rules: the terms of the p-equation (material rate, current gradients)."""
from __future__ import annotations

from cellmig.core.registry import Param
from cellmig.registries import FLOW_RULES

from .terms import Durotaxis, PolarisationDiffusion, PolarisationRate


class FlowRule:
    params = ()

    def __init__(self, **kw):
        for p in self.params:
            setattr(self, p.name, float(kw.get(p.name, p.default)))

    def terms(self, substrate, u: str | None = "u", p: str = "p", measure=None) -> list:  # pragma: no cover
        """The p-equation's terms; `measure` (F -> (m, ∂m/∂F)) is the reduction's flow measure."""
        raise NotImplementedError


@FLOW_RULES.register("diffusion_durotaxis")
class DiffusionDurotaxis(FlowRule):
    """ṗ = κ ∇²p + γ ∇E_s (the paper's eq. 6); γ = 0 leaves the durotactic term out."""

    params = (
        Param("kappa", "um^2/s", 0.3, minimum=0.0, exclusive_minimum=True, doc="polarisation diffusivity κ"),
        Param("gamma", "um/(kPa*s)", 0.0, minimum=0.0, example=1e-5,
              doc="durotactic sensitivity γ (hypothesis i: 0.01 μm/(MPa s) = 1e-5 μm/(kPa s))"),
    )

    def terms(self, substrate, u="u", p="p", measure=None):
        out = [PolarisationRate(u, p, measure), PolarisationDiffusion(self.kappa, u, p, measure)]
        # ∇E_s = 0 on a uniform substrate: the durotactic term is zero, so neither its volume
        # part nor its boundary integral on free sides (DurotaxisBoundary) is assembled. (For
        # the measure m = J of strip and membrane the two parts cancel exactly; for the slab's
        # contact measure they would not, but the term they stand for is zero.)
        if self.gamma and not substrate.is_uniform:
            out.append(Durotaxis(self.gamma, substrate, u, p, measure))
        return out
