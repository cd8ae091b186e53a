"""An actively contractile cell continuum: neo-Hookean plus an in-plane active tension.

Written as an energy only (cellmig.materials.energy.EnergyLaw); P and the tangent come by
automatic differentiation:

    Ψ(C) = μ/2 (tr C − 3) + T_a (a − 1),     a = √(C_xx C_yy − C_xy²)

a = |cof F e_z| is the area ratio of the material planes parallel to the substrate (a = λ
for the strip, det F₂ for the membrane). The active part costs energy in proportion to the
current basal area, so the monolayer pulls itself together: a constant in-plane tension
h0 T_a per unit current length (a surface tension of the sheet), whatever the thickness
does. S_a = 2 ∂Ψ_a/∂C = T_a a C₂⁻¹ in the plane (zero out of it). It is not an isotropic
T_a J: on an incompressible continuum that is a pressure, which Π (or the free top face,
σ_zz = 0) absorbs, and it would do nothing.

Homogeneous stretch of the strip, F = diag(λ, 1, 1/λ) (C = diag(λ², 1, λ⁻²), a = λ):

    Ψ(λ)  = μ/2 (λ² + λ⁻² − 2) + T_a (λ − 1)
    P_r   = dΨ/dλ  = μ (λ − λ⁻³) + T_a            (force per unit width N = h0 P_r)
    A_r   = d²Ψ/dλ² = μ (1 + 3 λ⁻⁴)
    σ_xx  = P_r λ  = μ (λ² − λ⁻²) + T_a λ          (the same from the solid, with Π = μ λ⁻²)

so a free strip without traction contracts homogeneously to the λ* < 1 with
μ (λ* − λ*⁻³) = −T_a. The membrane's equibiaxial stretch F₂ = λ I gives
P_r = (μ (λ − λ⁻⁵) + T_a λ) I.
"""
from __future__ import annotations

from cellmig.core.registry import Param
from cellmig.materials.energy import EnergyLaw, tm


class ActiveTension(EnergyLaw):
    """Neo-Hookean cell continuum with an in-plane active (contractile) tension T_a."""

    plugin_api = 1
    params = (
        Param("mu", "kPa", 2.5, minimum=0.0, exclusive_minimum=True, doc="shear modulus of the cell continuum"),
        Param("T_a", "kPa", 0.1, minimum=0.0, doc="active tension per unit height (in-plane force h0 T_a per length)"),
    )

    def psi(self, C, iv):
        a = tm.sqrt(C[0, 0] * C[1, 1] - C[0, 1] ** 2)
        return self.mu / 2 * (tm.trace(C) - 3) + self.T_a * (a - 1)
