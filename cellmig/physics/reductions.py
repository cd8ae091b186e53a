"""Kinematic reductions: strip (1D), membrane (2D plane stress), solid (3D mixed u–Π).

A reduction is a registered type (`cellmig.reductions` entry points) that tells the scene
builder (cellmig/model/parts.py), the diagnostics (diagnostics.py, mechanics.py), the momentum
term and the term checker everything that depends on how the cell layer is reduced — so
that none of them branches on a type name, on `mixed` or on the dimension. `Reduction`
below is that interface, method by method (in the spirit of MOOSE's registered objects
with their validParams — here `params` — and of PETSc's PetscDS, which holds a
discretisation's fields and pointwise functions):

    geometry      dim (of the mesh it applies to)
    fields        fields(degree, pressure_degree)        (Π only for the solid)
    conditions    conditions(mesh, leading, symmetry, region_axis), constrained_regions()
    start         initial_values(material), discretisation_warnings(degrees)
    checking      admissible_state(s) (a random state for `cellmig check`)
    terms         terms(parts, mechanics, free_region), built from the hooks
                  momentum_* (what Momentum evaluates), substrate_terms, flow_measure
    diagnostics   stress_at, measure_at, weight, height_at, positions, summary_axes,
                  profile_points (edges, σ for the outputs, contact measure, height)

The built-in ones embed the reduced deformation gradient F_r (d×d) into the full 3×3 F of
the material law, with incompressibility and the free top surface built in:

    strip     F = diag(λ, 1, 1/λ)              λ = 1 + ∂u/∂X
    membrane  F = [[F2, 0], [0, 1/det F2]]

so Π disappears and P_r = ∂Ψ(embed(F_r))/∂F_r, A_r = ∂P_r/∂F_r follow by the chain rule
from the law's P and A. One material file serves all three. The solid keeps the full F
and a pressure field Π (Taylor–Hood P2–P1; P1–P1 to show its failure).

`contact(F_r)` is the current substrate contact area per unit reference measure (strip:
λ per unit length, membrane: det F2 per unit area; the solid loaded through its
thickness: |cof(F) e_z| / h0 per unit reference volume), with its derivative in F_r: the
paper's traction is a force per unit *current* contact area.

"Point states" (`pts` below) are anything with `X` (…, dim), `values` {field: (…, k)} and
`grads` {field: (…, k, dim)}: a quadrature state (cellmig.core.terms.QuadState) or the
values a probe returns at points; the leading shape (…) is free.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.fieldspec import DirichletBC, Field
from cellmig.core.registry import Param
from cellmig.registries import REDUCTIONS

from .tensors import det_inv
from .terms import Contribution, Factored, Friction, Momentum, Propulsion, deformation_gradient

_I3 = np.eye(3)


class Reduction:
    """The interface of a kinematic reduction. Subclasses register with
    `@REDUCTIONS.register(name)` (or a `cellmig.reductions` entry point), set `dim` and
    `params`, and implement the methods that raise NotImplementedError; the others have
    the defaults of a reduction whose unknowns are a displacement u and a polarisation p
    with `dim` components each, whose conditions are p = n on leading edges and
    u·n = p·n = 0 on symmetry planes, and whose terms are the standard ones of
    cellmig.physics.terms (momentum, friction, propulsion, the flow rule's).
    """

    dim: int = 0          # dimension of the reference domain (mesh) the reduction applies to
    params = ()           # its parameters (validParams): a tuple of cellmig.core.registry.Param

    def __init__(self, **kw):
        unknown = set(kw) - {p.name for p in self.params}
        if unknown:
            raise TypeError(f"{type(self).__name__} has no parameter(s) {', '.join(sorted(unknown))}")
        for p in self.params:
            setattr(self, p.name, kw.get(p.name, p.default))

    # -- fields --------------------------------------------------------------------------
    def fields(self, degree: int, pressure_degree: int | None = None) -> list:
        """The unknown fields (cellmig.core.fields.Field) with their degrees: u and p with
        `dim` components of `degree`. `pressure_degree`: the config's request for a
        pressure-like field, if the reduction has one (ignored otherwise)."""
        return [Field("u", self.dim, degree), Field("p", self.dim, degree)]

    # -- conditions ----------------------------------------------------------------------
    def conditions(self, mesh, leading: list, symmetry: list, region_axis) -> list:
        """Dirichlet conditions (cellmig.core.fields.DirichletBC) of the scene: p = outward
        normal on the `leading` edges, u·n = p·n = 0 on the `symmetry` planes, plus the
        reduction's own. `region_axis(region, symmetry=False)` is the domain's knowledge of
        a region: its normal as (axis, sign) where it is an axis plane (of a structured
        shape; with symmetry=True, a symmetry plane named by its axis), else None (the
        normal is then computed from the mesh)."""
        from cellmig.core.geometry import region_normals     # PETSc: only when a scene is built
        bcs = []
        for region in leading:
            ax = region_axis(region)
            if ax is None:
                bcs.append(DirichletBC("p", region, region_normals(mesh, region)))
                continue
            k0, sign = ax
            for k in range(self.dim):
                bcs.append(DirichletBC("p", region, sign if k == k0 else 0.0, components=[k]))
        for region in symmetry:
            ax = region_axis(region, symmetry=True)
            if ax is None:
                raise ValueError(f"domain.symmetry: {region!r} is not a plane normal to an axis of this domain")
            bcs.append(DirichletBC("u", region, 0.0, components=[ax[0]]))
            bcs.append(DirichletBC("p", region, 0.0, components=[ax[0]]))
        return bcs + self.own_conditions()

    def own_conditions(self) -> list:
        """Conditions the reduction imposes whatever the scene (the slab's base). Default: none."""
        return []

    def constrained_regions(self) -> list:
        """Boundary regions where the reduction itself fixes p (besides leading edges and
        symmetry planes): no free boundary for terms integrated by parts. Default: none."""
        return []

    # -- start ---------------------------------------------------------------------------
    def initial_values(self, material) -> dict:
        """Constant initial values {field: value} other than zero (a consistent initial
        value of an algebraic field). Default: none."""
        return {}

    def discretisation_warnings(self, degrees: dict) -> list:
        """Warnings about the fields' degrees {field: degree} (e.g. an unstable pair). Default: none."""
        return []

    def admissible_state(self, s):
        """A random quadrature state of the term checker (cellmig.core.termcheck), made
        admissible for the reduction where it is not already (e.g. positions off an
        axis). Default: s unchanged."""
        return s

    # -- terms ---------------------------------------------------------------------------
    def terms(self, parts, mechanics: bool = True, free_region: str | None = None) -> list:
        """The scene's terms: momentum and the substrate's (friction, propulsion) if
        `mechanics`, then the flow rule's in the reduction's flow measure, and on
        `free_region` the boundary integrals of the flow terms integrated by parts."""
        out = []
        if mechanics:
            out.append(Momentum(self, parts.material, parts.h0))
            out += self.substrate_terms(parts)
        flow = parts.flow.terms(parts.substrate, "u" if mechanics else None, "p",
                                self.flow_measure if mechanics else None)
        out += flow
        if free_region:
            out += [t.boundary_term(free_region) for t in flow if hasattr(t, "boundary_term")]
        return out

    def substrate_terms(self, parts) -> list:
        """Friction and propulsion per unit current contact area (through `contact`)."""
        return [Friction(self, parts.traction.zeta, parts.h0), Propulsion(self, parts.traction, parts.substrate, parts.h0)]

    # flow_measure: None (the flow terms use det F) or a callable F -> (m, ∂m/∂F)
    flow_measure = None

    def contact(self, F, h0=None):  # pragma: no cover - interface
        """The current contact area per unit reference measure m(F) and ∂m/∂F, for the
        friction and propulsion terms (h0: the layer's height, for a reduction whose
        reference measure is a volume)."""
        raise NotImplementedError

    def contact_value(self, F, h0=None):
        """m(F) alone, for residuals (a reduction may compute it without the derivative)."""
        return self.contact(F, h0)[0]

    # what Momentum (cellmig.physics.terms) evaluates
    def momentum_fields(self, u: str, pressure: str) -> tuple:
        """The fields the momentum term tests (and reads): (u,) by default."""
        return (u,)

    def momentum_couplings(self, u: str, pressure: str) -> set:
        """The (test, trial) blocks of the momentum term's Jacobian."""
        return {(u, u)}

    def momentum_quadrature_degree(self, degrees: dict) -> int | None:
        """The quadrature degree that integrates the momentum term exactly, given the degrees
        {field: degree} of the fields it tests, or None for the scene's default. P1 fields on
        affine cells: F is constant per cell, so the stress term is too (and linear in a P1
        Π): one point integrates it exactly."""
        return 1 if all(d == 1 for d in degrees.values()) else None

    def momentum(self, material, s, kin, jacobian: bool, internal: dict, h0: float, u: str,
                 pressure: str) -> Contribution:  # pragma: no cover - interface
        """The momentum term's pointwise residual (and Jacobian blocks) at the quadrature
        state s, with kin = (F, J, F⁻¹) and the material's committed internal variables
        `internal`; the new internal variables go into the contribution's `internal`."""
        raise NotImplementedError

    # -- diagnostics ---------------------------------------------------------------------
    def stress_at(self, material, pts, internal=None):  # pragma: no cover - interface
        """Cauchy stress (…, k, k) at point states (see the module docstring) at the
        committed internal variables `internal`; component [0, 0] is the profile's and the
        internal's σ_xx (σ_rr of a radial reduction)."""
        raise NotImplementedError

    def measure_at(self, pts):
        """Current per reference measure of the layer (area ratio of strip and membrane,
        volume ratio of the solid): the "J [-]" output and, times `weight`, the measure the
        summary's area and centroids are taken over."""
        return det_inv(deformation_gradient(pts))[0]

    def weight(self, X):
        """The weight of the reference measure of the mesh (1; 2πR for a radial one)."""
        return 1.0

    def height_at(self, pts, h0: float):
        """Current monolayer height, or None where the reduction does not compute one."""
        return None

    def positions(self, X, u):
        """Current positions x = X + u of reference points X (the summary's edges and
        extremes are reported in them)."""
        return X + u

    summary_axes = "x"      # the axes along which the summary reports extents and centroids
    substrate_plane = None  # the number of components in the substrate's plane (None: all of them)

    def profile_points(self, mesh, layout, n: int = 201):
        """Reference points of the profile: along x through the middle of the domain."""
        lo, hi = mesh.bounding_box()
        mid = 0.5 * (lo + hi)
        P = np.tile(mid, (n, 1))
        P[:, 0] = np.linspace(lo[0], hi[0], n)
        return P


def node_points(mesh, layout):
    """The profile of a 1D mesh: its nodes (every rank gets all of them, sorted)."""
    _, X, _ = layout.field_slices_of_local("u")
    allx = np.unique(np.concatenate(mesh.comm.allgather(X[:, 0])), return_counts=True)[0]   # (no numpy.ma)
    return allx[:, None]


class PlaneStress(Reduction):
    """Shared by strip (d = 1) and membrane (d = 2)."""

    def embed(self, Fr: np.ndarray, second: bool = False):
        """F3 = embed(F_r), J = det F_r, F_r⁻ᵀ, D22 = ∂F3_zz/∂F_r and (second) H22 = ∂²F3_zz/∂F_r²."""
        d = self.dim
        n = Fr.shape[:-2]
        J, Finv = det_inv(Fr)
        FinvT = np.swapaxes(Finv, -1, -2)
        F3 = np.zeros(n + (3, 3))
        F3[..., :d, :d] = Fr
        for k in range(d, 2):
            F3[..., k, k] = 1.0
        F3[..., 2, 2] = 1.0 / J
        Jinv = (1.0 / J)[..., None, None]
        D22 = -FinvT * Jinv                                    # ∂(1/J)/∂F_r
        H22 = None
        if second:   # outer products by broadcasting: several times faster than einsum here
            H22 = (FinvT[..., :, :, None, None] * FinvT[..., None, None, :, :]
                   + FinvT[..., :, None, None, :] * Finv[..., None, :, :, None]) * Jinv[..., None, None]
        return F3, J, FinvT, D22, H22

    def response(self, material, Fr: np.ndarray, tangent: bool, internal=None, dt=0.0):
        """Reduced first Piola stress P_r (.., d, d) and tangent A_r (.., d, d, d, d)."""
        d = self.dim
        shp = Fr.shape[:-2]
        F3, J, FinvT, D22, H22 = self.embed(Fr, second=tangent)
        res = material.evaluate(F3.reshape(-1, 3, 3), tangent, internal, dt)
        P3 = res.P.reshape(shp + (3, 3))
        P33 = P3[..., 2, 2, None, None]
        Pr = P3[..., :d, :d] + P33 * D22
        Ar = None
        if tangent:
            A3 = np.broadcast_to(res.A, (int(np.prod(shp)), 3, 3, 3, 3)).reshape(shp + (3, 3, 3, 3))
            a = A3[..., :d, :d, :d, :d]
            b = A3[..., :d, :d, 2, 2]
            c = A3[..., 2, 2, :d, :d]
            e = A3[..., 2, 2, 2, 2][..., None, None, None, None]
            Dk = D22[..., None, None, :, :]
            Di = D22[..., :, :, None, None]
            Ar = a + b[..., :, :, None, None] * Dk + Di * c[..., None, None, :, :] + e * Di * Dk + P33[..., None, None] * H22
        return Pr, Ar, {k: v.reshape(shp + v.shape[1:]) for k, v in res.new_internal.items()}

    def momentum(self, material, s, kin, jacobian, internal, h0, u, pressure):
        """∫ h0 P_r(F_r) : ∇φ."""
        P, A, new = self.response(material, kin[0], jacobian, internal, s.dt)
        out = Contribution(f1={u: h0 * P}, internal=new)
        if jacobian:
            out.add_g(u, u, "g3", h0 * A)
        return out

    def cauchy(self, material, Fr, internal=None):
        """In-plane Cauchy stress σ = P_r F_rᵀ (σ_zz = 0, J = 1 built in) at the committed
        internal variables `internal` (a zero step: they do not evolve)."""
        Pr, _, _ = self.response(material, Fr, False, internal, 0.0)
        return np.einsum("...ik,...jk->...ij", Pr, Fr)

    def stress_at(self, material, pts, internal=None):
        return self.cauchy(material, deformation_gradient(pts), internal)

    def height(self, Fr, h0):
        """Current monolayer height h = h0 λ_z = h0 / det F_r."""
        return h0 / det_inv(Fr)[0]

    def height_at(self, pts, h0):
        return self.height(deformation_gradient(pts), h0)

    def contact(self, Fr, h0=None):
        J, Finv = det_inv(Fr)
        return J, J[..., None, None] * np.swapaxes(Finv, -1, -2)


_IDENTITY_BATCHES: dict = {}


def _identities(n: int) -> np.ndarray:
    """n 3×3 identities, a new array (a copy of one kept per n: one call where zeros and
    three writes were four, on the strip's every residual)."""
    eye = _IDENTITY_BATCHES.get(n)
    if eye is None:
        if len(_IDENTITY_BATCHES) > 16:
            _IDENTITY_BATCHES.clear()
        eye = _IDENTITY_BATCHES[n] = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    return eye.copy()


@REDUCTIONS.register("strip")
class Strip(PlaneStress):
    """1D band, long in y, spreading in x: F = diag(λ, 1, 1/λ), h = h0/λ."""
    dim = 1

    def response(self, material, Fr, tangent, internal=None, dt=0.0):
        """PlaneStress.response written out for F_r = λ (…, 1, 1): P_r = P_xx + P_zz D and
        A_r = A_xxxx + A_xxzz D + D A_zzxx + A_zzzz D² + P_zz H with D = −λ⁻², H = 2 λ⁻³ — the
        same operations in the same order as the general chain rule (bit-identical), without
        its (…, 3, 3, 3, 3) temporaries (the strip's hot path: every residual and Jacobian)."""
        shp = Fr.shape[:-2]
        lam = Fr.reshape(-1)
        inv = 1.0 / lam                                         # F_r⁻¹ = 1/J
        F3 = _identities(len(lam))
        F3[:, 0, 0] = lam
        F3[:, 2, 2] = inv
        res = material.evaluate(F3, tangent, internal, dt)
        P = res.P
        Pzz = P[:, 2, 2]
        inv2 = inv * inv                                        # −∂F_zz/∂λ
        # P_xx + P_zz (−λ⁻²), written as a difference: the same bits (negation is exact)
        Pr = (P[:, 0, 0] - Pzz * inv2).reshape(shp + (1, 1))
        Ar = None
        if tangent:
            D = -inv2                                           # ∂F_zz/∂λ
            A = res.A
            H = (inv2 + inv2) * inv                             # ∂²F_zz/∂λ²
            Ar = (A[..., 0, 0, 0, 0] + A[..., 0, 0, 2, 2] * D + D * A[..., 2, 2, 0, 0]
                  + A[..., 2, 2, 2, 2] * D * D + Pzz * H).reshape(shp + (1, 1, 1, 1))
        return Pr, Ar, {k: v.reshape(shp + v.shape[1:]) for k, v in res.new_internal.items()}

    def contact(self, Fr, h0=None):
        """λ and ∂λ/∂F_r = λ · λ⁻¹ (PlaneStress.contact's numbers, without its general det/inverse)."""
        J = Fr[..., 0, 0]
        return J, J[..., None, None] * (1.0 / Fr)

    def contact_value(self, Fr, h0=None):
        """λ alone (a residual): contact's first value without its derivative."""
        return Fr[..., 0, 0]

    def profile_points(self, mesh, layout, n=201):
        """The nodes."""
        return node_points(mesh, layout)


@REDUCTIONS.register("membrane")
class Membrane(PlaneStress):
    """2D thin sheet in plane stress: F = [[F2, 0], [0, 1/det F2]], h = h0/det F2."""
    dim = 2
    summary_axes = "xy"


@REDUCTIONS.register("solid")
class Solid(Reduction):
    """3D slab, mixed u–Π with ∫ q (J − 1) dV = 0; traction through the thickness or basal."""
    dim = 3
    summary_axes = "xy"
    substrate_plane = 2     # x, y: the substrate has no friction or traction along z
    params = (
        Param("pressure_degree", None, 1, kind="int", choices=(1, 2),
              doc="degree of Π: 1 with P2 displacement is Taylor–Hood; with P1 displacement it is the unstable pair"),
        Param("loading", None, "thickness", kind="str", choices=("thickness", "basal"),
              doc="traction spread through the thickness as a body force, or on the basal face only"),
    )

    def __init__(self, **kw):
        super().__init__(**kw)
        self.flow_measure = _ContactDensity(self)

    def fields(self, degree, pressure_degree=None):
        """u, p and the pressure Π (degree: the config's, else the reduction's pressure_degree)."""
        return super().fields(degree) + [Field("Pi", 1, pressure_degree or self.pressure_degree)]

    def own_conditions(self):
        """The base stays on the substrate (u_z = 0) and p has no out-of-plane part (p_z = 0
        on top and base)."""
        bcs = [DirichletBC("u", "bottom", 0.0, components=[2])]
        for region in self.constrained_regions():
            bcs.append(DirichletBC("p", region, 0.0, components=[2]))
        return bcs

    def constrained_regions(self):
        return ["bottom", "top"]

    def initial_values(self, material):
        """Π0 = ∂Ψ/∂F(I)_zz (μ for neo-Hookean): the rest state is stress-free."""
        return {"Pi": float(material.stress(np.eye(3)[None])[0, 2, 2])}

    def discretisation_warnings(self, degrees):
        if degrees.get("u") == 1 and degrees.get("Pi") == 1:
            return ["P1-P1 for the incompressible solid violates the inf-sup condition: the pressure "
                    "will show spurious (checkerboard) modes; use degree 2 (Taylor-Hood P2-P1)"]
        return []

    def substrate_terms(self, parts):
        """In-plane friction; the traction spread through the thickness (per current contact
        area |cof F e_z| / h0) or, loading = basal, on the basal face only: per current basal
        area, |cof F e_z| per reference area (contact measure with h0 = 1), integrated over
        the region `bottom`."""
        if self.loading == "basal":
            fr = Friction(self, parts.traction.zeta, 1.0, in_plane=self.substrate_plane)
            pr = Propulsion(self, parts.traction, parts.substrate, 1.0)
            fr.region = pr.region = "bottom"
            return [fr, pr]
        return [Friction(self, parts.traction.zeta, parts.h0, in_plane=self.substrate_plane),
                Propulsion(self, parts.traction, parts.substrate, parts.h0)]

    def momentum_fields(self, u, pressure):
        return (u, pressure)

    def momentum_couplings(self, u, pressure):
        return {(u, u), (u, pressure), (pressure, u)}

    def momentum(self, material, s, kin, jacobian, internal, h0, u, pressure):
        """∫ (P(F) − Π cof F) : ∇φ − q (J − 1)."""
        out = Contribution()
        F, J, Finv = kin
        nc, nq = s.shape
        res = material.evaluate(F.reshape(-1, 3, 3), jacobian, internal, s.dt)
        P = res.P.reshape(F.shape)
        Pi = s.values[pressure][..., 0]
        FinvT = np.swapaxes(Finv, -1, -2)
        cof = J[..., None, None] * FinvT
        out.add("f1", u, P - Pi[..., None, None] * cof)
        out.add("f0", pressure, -(J - 1.0)[..., None])
        if jacobian:
            # A − Π ∂cof/∂F, ∂cof_iJ/∂F_aB = (cof_iJ cof_aB − cof_iB cof_aJ)/J: the pressure part
            # as an outer and a swapped product of cof (18 numbers a point, not 81); the law's
            # A as δ_ik G_JL where it says so (A_compact: neo-Hookean μ I, the same everywhere,
            # whose element matrix the assembler computes once), else as it is
            g3 = Factored("g3")
            G = getattr(res, "A_compact", None)
            if G is not None:
                G = np.asarray(G, float)
                g3.add("kron", _I3, G if G.ndim == 2 else G.reshape(F.shape))
            else:
                g3.rest = res.A.reshape(F.shape + (3, 3))
            sp = Pi / J
            g3.add("outer", cof, cof, -sp).add("swap", cof, cof, sp)
            out.add_g(u, u, "g3", g3)
            out.add_g(u, pressure, "g2", -cof[..., None])
            out.add_g(pressure, u, "g1", -cof[:, :, None])
        out.internal.update({k: v.reshape((nc, nq) + v.shape[1:]) for k, v in res.new_internal.items()})
        return out

    def cauchy(self, material, F, Pi, internal=None):
        """σ = J⁻¹ P Fᵀ − Π I at the committed internal variables `internal` (a zero step)."""
        J, Finv = det_inv(F)
        P = material.evaluate(F.reshape(-1, 3, 3), False, internal, 0.0).P.reshape(F.shape)
        return np.einsum("...ik,...jk->...ij", P, F) / J[..., None, None] - Pi[..., None, None] * np.eye(3)

    def stress_at(self, material, pts, internal=None):
        return self.cauchy(material, deformation_gradient(pts), pts.values["Pi"][..., 0], internal)


    def contact(self, F, h0, normal=(0.0, 0.0, 1.0)):
        """|cof(F) N| / h0 and its derivative in F."""
        N = np.asarray(normal, float)
        J, Finv = det_inv(F)
        cof = J[..., None, None] * np.swapaxes(Finv, -1, -2)
        c = cof @ N                                                # cof(F) N, (.., 3)
        nrm = np.sqrt((c * c).sum(axis=-1))
        # ∂c_i/∂F_aB = (c_i cof_aB − cof_iB c_a)/J, contracted with ĉ = c/|c| in closed form
        # (the full ∂cof/∂F, 81 entries a point, is never formed)
        chat = c / nrm[..., None]
        dm = (nrm[..., None, None] * cof - c[..., :, None] * np.matmul(chat[..., None, :], cof))
        return nrm / h0, dm / (h0 * J)[..., None, None]

    def contact_value(self, F, h0, normal=(0.0, 0.0, 1.0)):
        """|cof(F) N| / h0 alone (a residual): the same numbers as contact's, without ∂m/∂F."""
        N = np.asarray(normal, float)
        J, Finv = det_inv(F)
        if N[0] == 0.0 and N[1] == 0.0 and N[2] == 1.0:
            c = J[..., None] * Finv[..., 2, :]                     # cof(F) e_z, the column alone
        else:
            c = (J[..., None, None] * np.swapaxes(Finv, -1, -2)) @ N
        return np.sqrt((c * c).sum(axis=-1)) / h0


class _ContactDensity:
    """The solid's flow measure: the current contact-area density |cof F e_z| (per unit
    reference volume × h0), F -> (m, ∂m/∂F), with value(F) -> m alone for residuals."""

    def __init__(self, solid):
        self.solid = solid

    def __call__(self, F):
        return self.solid.contact(F, 1.0)

    def value(self, F):
        return self.solid.contact_value(F, 1.0)
