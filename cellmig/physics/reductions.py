"""Kinematic reductions: strip (1D), membrane (2D plane stress), solid (3D mixed u–Π).

A reduction embeds the reduced deformation gradient F_r (d×d) into the full 3×3 F of the
material law, with incompressibility and the free top surface built in:

    strip     F = diag(λ, 1, 1/λ)              λ = 1 + ∂u/∂X
    membrane  F = [[F2, 0], [0, 1/det F2]]

so Π disappears and P_r = ∂Ψ(embed(F_r))/∂F_r, A_r = ∂P_r/∂F_r follow by the chain rule
from the law's P and A. One material file serves all three. The solid keeps the full F
and a pressure field Π (Taylor–Hood P2–P1; P1–P1 to show its failure).

`contact(F_r)` is the current substrate contact area per unit reference measure (strip:
λ per unit length, membrane: det F2 per unit area; the solid loaded through its
thickness: |cof(F) e_z| / h0 per unit reference volume), with its derivative in F_r: the
paper's traction is a force per unit *current* contact area.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.registries import REDUCTIONS

from .tensors import det_inv


class Reduction:
    dim: int = 0
    mixed: bool = False
    params = ()

    def __init__(self, **kw):
        for p in self.params:
            setattr(self, p.name, kw.get(p.name, p.default))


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

    def response(self, material, Fr: np.ndarray, tangent: bool, history=None, dt=0.0):
        """Reduced first Piola stress P_r (.., d, d) and tangent A_r (.., d, d, d, d)."""
        d = self.dim
        shp = Fr.shape[:-2]
        F3, J, FinvT, D22, H22 = self.embed(Fr, second=tangent)
        res = material.evaluate(F3.reshape(-1, 3, 3), tangent, history, dt)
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
        return Pr, Ar, {k: v.reshape(shp + v.shape[1:]) for k, v in res.new_history.items()}

    def cauchy(self, material, Fr, history=None):
        """In-plane Cauchy stress σ = P_r F_rᵀ (σ_zz = 0, J = 1 built in) at the committed
        internal variables `history` (a zero step: they do not evolve)."""
        Pr, _, _ = self.response(material, Fr, False, history, 0.0)
        return np.einsum("...ik,...jk->...ij", Pr, Fr)

    def height(self, Fr, h0):
        """Current monolayer height h = h0 λ_z = h0 / det F_r."""
        return h0 / det_inv(Fr)[0]

    def contact(self, Fr):
        J, Finv = det_inv(Fr)
        return J, J[..., None, None] * np.swapaxes(Finv, -1, -2)


@REDUCTIONS.register("strip")
class Strip(PlaneStress):
    """1D band, long in y, spreading in x: F = diag(λ, 1, 1/λ), h = h0/λ."""
    dim = 1


@REDUCTIONS.register("membrane")
class Membrane(PlaneStress):
    """2D thin sheet in plane stress: F = [[F2, 0], [0, 1/det F2]], h = h0/det F2."""
    dim = 2


@REDUCTIONS.register("solid")
class Solid(Reduction):
    """3D slab, mixed u–Π with ∫ q (J − 1) dV = 0; traction through the thickness or basal."""
    dim = 3
    mixed = True
    params = (
        Param("pressure_degree", None, 1, kind="int", choices=(1, 2),
              doc="degree of Π: 1 with P2 displacement is Taylor–Hood; with P1 displacement it is the unstable pair"),
        Param("loading", None, "thickness", kind="str", choices=("thickness", "basal"),
              doc="traction spread through the thickness as a body force, or on the basal face only"),
    )

    def cauchy(self, material, F, Pi, history=None):
        """σ = J⁻¹ P Fᵀ − Π I at the committed internal variables `history` (a zero step)."""
        J, Finv = det_inv(F)
        P = material.evaluate(F.reshape(-1, 3, 3), False, history, 0.0).P.reshape(F.shape)
        return np.einsum("...ik,...jk->...ij", P, F) / J[..., None, None] - Pi[..., None, None] * np.eye(3)

    def flow_measure(self, F):
        """The current contact-area density |cof F e_z| (per unit reference volume × h0)."""
        m, dm = self.contact(F, 1.0)
        return m, dm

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
        dm = (nrm[..., None, None] * cof - c[..., :, None] * np.einsum("...i,...iB->...B", chat, cof)[..., None, :])
        return nrm / h0, dm / (h0 * J)[..., None, None]
