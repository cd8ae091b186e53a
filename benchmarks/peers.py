"""Peers measured in the same run, on the same scene, at matched error.

(a) The strip model written the way a modeller would without a framework: finite
    differences on a uniform reference grid (staggered stretches, half cells at the free
    edges) and scipy's solve_ivp (BDF, with the Jacobian's band sparsity given so that
    scipy colours its finite differences).
(b) 2D: scikit-fem assembling the same membrane residual and Jacobian (neo-Hookean plane
    stress + friction) on the same mesh, against our assembly.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sps
from scipy.integrate import solve_ivp

MU, H0, ZETA, FREF, XI, EREF, KAPPA = 2.5, 6.0, 1.0, 0.25, 0.0, 8.0, 0.3


def fd_strip(n: int, rtol: float, t_end=8 * 3600.0, L=500.0, gamma=0.0, E0=20.0, grad=0.0, xi=XI):
    """The strip by finite differences + solve_ivp(BDF). Returns times (hours), edge displacements, wall."""
    X = np.linspace(-L / 2, L / 2, n + 1)
    h = X[1] - X[0]
    npi = n - 1                                   # p is prescribed at both ends

    def E_of(x):
        return E0 + grad * x

    def rhs(t, y):
        u = y[: n + 1]
        p = np.concatenate([[-1.0], y[n + 1:], [1.0]])
        lam = 1.0 + np.diff(u) / h                # at the midpoints
        N = MU * H0 * (lam - lam ** -3)
        x = X + u
        ft = FREF + xi * E_of(x) / EREF
        lam_n = np.empty(n + 1)
        lam_n[1:-1] = 0.5 * (lam[1:] + lam[:-1])
        lam_n[0], lam_n[-1] = lam[0], lam[-1]
        w = np.full(n + 1, h)
        w[0] = w[-1] = h / 2                      # half cells at the free edges
        dN = np.zeros(n + 1)
        dN[:-1] += N
        dN[1:] -= N                               # N(edge) = 0: free ends
        udot = (dN + w * lam_n * ft * p) / (w * ZETA * lam_n)
        q = KAPPA / lam * np.diff(p) / h + gamma * E_of(0.5 * (x[1:] + x[:-1]))   # flux at midpoints
        pdot = np.diff(q) / h / lam_n[1:-1]
        return np.concatenate([udot, pdot])

    nn = n + 1 + npi
    S = sps.lil_matrix((nn, nn))
    for i in range(n + 1):
        for j in range(max(0, i - 2), min(n + 1, i + 3)):
            S[i, j] = 1
        for j in range(max(0, i - 2), min(npi, i + 2)):
            S[i, n + 1 + j] = 1
    for k in range(npi):
        i = k + 1
        for j in range(max(0, i - 2), min(n + 1, i + 3)):
            S[n + 1 + k, j] = 1
        for j in range(max(0, k - 1), min(npi, k + 2)):
            S[n + 1 + k, n + 1 + j] = 1
    y0 = np.zeros(nn)
    t_eval = np.arange(0.0, t_end + 1, 3600.0)
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, t_end), y0, method="BDF", jac_sparsity=S.tocsr(), rtol=rtol, atol=rtol * 1e-2,
                    t_eval=t_eval)
    wall = time.perf_counter() - t0
    u = sol.y[: n + 1]
    return {"times": sol.t, "disp_left": u[0], "disp_right": u[-1], "wall": wall, "nfev": sol.nfev,
            "success": bool(sol.success), "profile": None}


def skfem_membrane_assembly(n: int, repeat: int = 3):
    """scikit-fem: residual and Jacobian of the neo-Hookean membrane + friction (hand-written forms)."""
    import skfem
    from skfem.helpers import ddot, det, dot, grad, inv, transpose
    m = skfem.MeshTri.init_tensor(np.linspace(0, 500.0, n + 1), np.linspace(0, 500.0, n + 1))
    ib = skfem.Basis(m, skfem.ElementVector(skfem.ElementTriP1()), intorder=2)
    rng = np.random.default_rng(0)
    U = 0.01 * rng.standard_normal(ib.N)
    V = 0.01 * rng.standard_normal(ib.N)
    eye = np.eye(2)[:, :, None, None]

    def kin(w):
        F = grad(w["u"]) + eye
        J = det(F)
        FiT = transpose(inv(F))
        return F, J, FiT

    @skfem.LinearForm
    def residual(v, w):
        F, J, FiT = kin(w)
        P = MU * (F - FiT / J ** 2)
        return H0 * ddot(P, grad(v)) + J * ZETA * dot(w["ud"], v)

    @skfem.BilinearForm
    def jacobian(du, v, w):
        F, J, FiT = kin(w)
        gdu = grad(du)
        # A:∇δu = μ(∇δu + 2 J⁻² (F⁻ᵀ:∇δu) F⁻ᵀ + J⁻² F⁻ᵀ ∇δuᵀ F⁻ᵀ)
        tr = ddot(FiT, gdu)
        Adu = MU * (gdu + 2 * tr * FiT / J ** 2 + np.einsum("ij...,kj...,kl...->il...", FiT, gdu, FiT) / J ** 2)
        # friction: J ζ u̇·v, ∂/∂u through J (J F⁻ᵀ : ∇δu) and ∂/∂u̇ with shift 10
        return H0 * ddot(Adu, grad(v)) + J * tr * ZETA * dot(w["ud"], v) + 10.0 * J * ZETA * dot(du, v)

    tr, tj = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        uw, udw = ib.interpolate(U), ib.interpolate(V)
        skfem.asm(residual, ib, u=uw, ud=udw)
        tr.append(time.perf_counter() - t)
        t = time.perf_counter()
        uw, udw = ib.interpolate(U), ib.interpolate(V)
        skfem.asm(jacobian, ib, u=uw, ud=udw)
        tj.append(time.perf_counter() - t)
    return {"dofs": int(ib.N), "residual_s": float(np.median(tr)), "jacobian_s": float(np.median(tj))}


def ours_membrane_assembly(n: int, repeat: int = 3):
    """The same on cellmig (serial), through the assembly benchmark's own measurement."""
    from mpi4py import MPI

    from assembly import ours
    r = ours(n, repeat, comm=MPI.COMM_SELF, length=500.0)
    return {"dofs": r["dofs"], "residual_s": r["residual_s"], "jacobian_s": r["jacobian_s"]}
