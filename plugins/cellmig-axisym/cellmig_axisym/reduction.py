"""The axisymmetric reduction: a circular island of cells as a 1D radial problem.

The mesh is the reference radius R ∈ [0, R0] (a 1D domain whose left end, the region
`axis`, is at R = 0); the displacement is radial, u = u(R) e_r, so the current radius is
r = R + u and the deformation gradient of the thin sheet (plane stress, incompressible) is

    F = diag(λ_r, λ_θ, 1/(λ_r λ_θ)),   λ_r = 1 + du/dR,   λ_θ = (R + u)/R.

The in-plane part diag(λ_r, λ_θ) goes through the membrane's plane-stress embedding (the
same material laws, unchanged). Every integral carries the reference weight 2πR dR; the
contact measure per unit reference area is λ_r λ_θ (current area 2πr dr = λ_r λ_θ 2πR dR).
Conditions: p = e_r (p_r = 1) on the leading edge; u = 0 and p_r = 0 on the axis (regular
at R = 0). The substrate is read as E_s(r): a config's E_s(x) is taken at x = r, so a
uniform substrate is a homogeneous one and any other a radially symmetric one.

The weak forms, the derivation of the flow rule's hoop term and the tangents: README.md.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from cellmig.core.fieldspec import DirichletBC
from cellmig.core.terms import DomainError
from cellmig.core.registry import Param
from cellmig.core.terms import Contribution
from cellmig.physics.flow_rules import DiffusionDurotaxis
from cellmig.physics.reductions import Membrane, Reduction, node_points
from cellmig.physics.terms import Momentum

from .terms import AxiDurotaxis, AxiFriction, AxiPolarisationDiffusion, AxiPolarisationRate, AxiPropulsion, stretches

TWO_PI = 2.0 * np.pi


class Axisymmetric(Reduction):
    """Circular island, radial motion only: F = diag(λ_r, (R+u)/R, 1/(λ_r λ_θ)) on R ∈ [0, R0]."""

    plugin_api = 1
    dim = 1
    params = (
        Param("axis", None, "axis", kind="str",
              doc="the boundary region at R = 0 (the symmetry axis: u = 0, p_r = 0 there)"),
    )

    def __init__(self, **kw):
        super().__init__(**kw)
        self.sheet = Membrane()        # the plane-stress embedding of diag(λ_r, λ_θ)

    # -- conditions ----------------------------------------------------------------------
    def conditions(self, mesh, leading, symmetry, region_axis):
        """p_r = 1 (p = e_r) on the leading edges; u = 0 and p_r = 0 on the axis. No
        symmetry planes: the reduction is its own symmetry."""
        if symmetry:
            raise ValueError(f"domain.symmetry: the axisymmetric reduction takes no symmetry planes (got {symmetry})")
        if self.axis in leading:
            raise ValueError(f"domain.leading_edges: {self.axis!r} is the axis (R = 0) of the axisymmetric reduction")
        bcs = [DirichletBC("p", region, 1.0) for region in leading]
        return bcs + [DirichletBC("u", self.axis, 0.0), DirichletBC("p", self.axis, 0.0)]

    def constrained_regions(self):
        return [self.axis]

    # -- terms ---------------------------------------------------------------------------
    def terms(self, parts, mechanics=True, free_region=None):
        """Momentum (the standard term, evaluated by `momentum` below), friction and
        propulsion per unit current area, and the radial form of the diffusion–durotaxis
        rule (no boundary integrals: p is fixed at both ends)."""
        flow = parts.flow
        if type(flow) is not DiffusionDurotaxis:
            raise ValueError("the axisymmetric reduction has the terms of the diffusion_durotaxis flow rule only "
                             f"(got {type(flow).__name__}); a flow rule with other terms needs their radial form")
        u = "u" if mechanics else None
        out = []
        if mechanics:
            out += [Momentum(self, parts.material, parts.h0),
                    AxiFriction(parts.traction.zeta),
                    AxiPropulsion(parts.traction, parts.substrate)]
        out += [AxiPolarisationRate(u), AxiPolarisationDiffusion(flow.kappa, u)]
        if flow.gamma and not parts.substrate.is_uniform:
            out.append(AxiDurotaxis(flow.gamma, parts.substrate, u))
        return out

    def momentum_quadrature_degree(self, degrees):
        """None: R and u/R vary in a cell, so one point is not exact even for P1."""
        return None

    def _sheet_F(self, lr, lt):
        Fr = np.zeros(lr.shape + (2, 2))
        Fr[..., 0, 0] = lr
        Fr[..., 1, 1] = lt
        return Fr

    def momentum(self, material, s, kin, jacobian, internal, h0, u, pressure):
        """∫ h0 (P_rr δλ_r + P_θθ δλ_θ) 2πR dR with δλ_r = φ', δλ_θ = φ/R:
        f1 = 2πR h0 P_rr, f0 = 2π h0 P_θθ (P = the membrane's reduced Piola stress)."""
        R, uu, lr, lt = stretches(s, u)
        if lt.size and not (lt > 0).all():
            raise DomainError(f"lambda_theta <= 0 at {(lt <= 0).sum()} quadrature point(s)")
        P, A, new = self.sheet.response(material, self._sheet_F(lr, lt), jacobian, internal, s.dt)
        w = TWO_PI * h0
        out = Contribution()
        out.add("f1", u, (w * R * P[..., 0, 0])[..., None, None])
        out.add("f0", u, (w * P[..., 1, 1])[..., None])
        if jacobian:
            e = (Ellipsis, None, None, None, None)
            out.add_g(u, u, "g3", (w * R * A[..., 0, 0, 0, 0])[e])
            out.add_g(u, u, "g2", (w * A[..., 0, 0, 1, 1])[e[:-1]])       # ∂λ_θ/∂u = 1/R
            out.add_g(u, u, "g1", (w * A[..., 1, 1, 0, 0])[e[:-1]])
            out.add_g(u, u, "g0", (w * A[..., 1, 1, 1, 1] / R)[e[:-2]])
        out.internal.update(new)
        return out

    def admissible_state(self, s):
        """Positions on the positive R axis, off the axis (R ∈ [50, 150] μm for the checker's
        X of ±100 μm), so that λ_θ = 1 + u/R is near 1."""
        s.X = 50.0 + np.abs(s.X)
        return s

    # -- diagnostics ---------------------------------------------------------------------
    def stress_at(self, material, pts, internal=None):
        """diag(σ_rr, σ_θθ) (σ_zz = 0); at R = 0, λ_θ = λ_r (regularity)."""
        _, _, lr, lt = stretches(pts, "u")
        return self.sheet.cauchy(material, self._sheet_F(lr, lt), internal)

    def measure_at(self, pts):
        """The area ratio λ_r λ_θ."""
        _, _, lr, lt = stretches(pts, "u")
        return lr * lt

    def weight(self, X):
        """2πR: the reference area of a ring per unit R."""
        return TWO_PI * X[..., 0]

    def height_at(self, pts, h0):
        return h0 / self.measure_at(pts)

    def profile_points(self, mesh, layout, n=201):
        """The nodes, from the axis to the edge."""
        return node_points(mesh, layout)


def point_state(R, u, du):
    """A point state at radii R with u and du/dR (for scripts and tests)."""
    R = np.asarray(R, float)
    return SimpleNamespace(X=R[..., None], values={"u": np.asarray(u, float)[..., None]},
                           grads={"u": np.asarray(du, float)[..., None, None]})
