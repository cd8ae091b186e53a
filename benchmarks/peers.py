"""Peers measured in the same run, on the same scene, at matched error.

Each peer is written the way a careful modeller would write it without a framework, from
/work/shared/MODEL.md alone (nothing here imports cellmig), and given what such a modeller
gives a stiff solver: an analytic Jacobian in its band structure.

(a) `p1be_strip`: the strip by P1 finite elements on the reference interval and backward
    Euler, vectorised numpy over cells × Gauss points, its own Newton with the analytic
    Jacobian, stored banded (u and p interleaved node by node: 3 sub- and 3
    super-diagonals) and solved by LAPACK's banded LU (scipy.linalg.solve_banded). As a
    whole process: `python benchmarks/peers.py p1be --cells 250 --dt 60 --out DIR`.
(b) `fd_strip`: the strip by finite differences on a uniform reference grid (staggered
    stretches, half cells at the free edges) and scipy's solve_ivp, with the analytic banded
    Jacobian (packed for LSODA, sparse for BDF/Radau) and an atol per variable
    (displacements in μm, p in [-1, 1]). `fd_grid` searches (cells, rtol, atol) for the
    cheapest run at each error.
(c) 2D: scikit-fem assembling the same membrane residual and Jacobian (neo-Hookean plane
    stress + friction) on the same mesh, against our assembly (common.membrane_assembly,
    outside this file).

Only numpy at import: scipy is imported where it is used, so that the whole-process time of
(a) is what such a script costs.
"""
from __future__ import annotations

import time

import numpy as np

MU, H0, ZETA, FREF, XI, EREF, KAPPA = 2.5, 6.0, 1.0, 0.25, 0.0, 8.0, 0.3
HOUR = 3600.0
BAND = 3          # u, p interleaved node by node: neighbours couple within 3 places


def _packed_to_sparse(ab):
    """LAPACK/LSODA packed band (ab[BAND + i - j, j] = A[i, j]) to a CSC matrix."""
    import scipy.sparse as sps
    m = ab.shape[1]
    return sps.dia_matrix((ab, np.arange(BAND, -BAND - 1, -1)), shape=(m, m)).tocsc()


def _pack_blocks(blocks, m):
    """Node-block tridiagonal Jacobian → packed band. blocks[d][i] (d = -1, 0, 1) is the 2×2
    block coupling node i's (u, p) rows to node i+d's (u, p) columns (zeros where i+d is outside)."""
    nn = m // 2
    ab = np.zeros((2 * BAND + 1, m))
    for d, B in blocks.items():
        i = np.arange(nn)
        ok = (i + d >= 0) & (i + d < nn)
        i = i[ok]
        for f in range(2):
            for g in range(2):
                ab[BAND + f - g - 2 * d, 2 * (i + d) + g] = B[ok, f, g]
    return ab


# ---------------------------------------------------------------------------------------------
# (a) P1 finite elements + backward Euler, own Newton, banded LU
# ---------------------------------------------------------------------------------------------

class P1Strip:
    """Residual and analytic Jacobian of the strip's backward-Euler step (MODEL.md, 'Strip'):

        ∫ N(λ) φ_X dX + ∫ λ (ζ u̇ − f̃(x) p) φ dX = 0,    N = μ h0 (λ − λ⁻³),  f̃ = f_ref + ξ E_s(x)/E_ref
        ∫ λ ṗ ψ dX + ∫ (κ/λ) p_X ψ_X dX + ∫ γ E_s(x) ψ_X dX = 0,   p = ∓1 at the edges

    on the reference interval [−L/2, L/2], x = X + u, E_s(x) = E0 + grad·x. P1 for u and p,
    two Gauss points per cell (exact here: λ is constant in a cell, the rest is at most cubic).
    Unknowns interleaved y = (u0, p0, u1, p1, …): the Jacobian is banded, 3 + 3 diagonals.
    """

    def __init__(self, n, L=500.0, mu=MU, h0=H0, zeta=ZETA, fref=FREF, xi=XI, eref=EREF, kappa=KAPPA,
                 gamma=0.0, E0=20.0, grad=0.0):
        self.n, self.h = n, L / n
        self.X = np.linspace(-L / 2, L / 2, n + 1)
        self.mu, self.h0, self.zeta, self.fref, self.xi, self.eref = mu, h0, zeta, fref, xi, eref
        self.kappa, self.gamma, self.E0, self.grad = kappa, gamma, E0, grad
        g = np.array([-1.0, 1.0]) / np.sqrt(3.0)
        self.w = self.h / 2                                        # Gauss weight
        self.S = np.column_stack([(1 - g) / 2, (1 + g) / 2])      # S[q, i]: shape function i at point q
        self.SS = np.einsum("qi,qj->qij", self.S, self.S).reshape(2, 4)   # s_i s_j at the points
        self.mass = self.w * self.SS.sum(0).reshape(2, 2)          # ∫ s_i s_j over a cell
        self.Xq = 0.5 * (self.X[:-1, None] + self.X[1:, None]) + g[None, :] * self.h / 2
        m = 2 * (n + 1)
        e, a, b = np.meshgrid(np.arange(n), np.arange(4), np.arange(4), indexing="ij")
        self._flat = ((BAND + a - b) * m + 2 * e + b).ravel()     # K[e, a, b] → packed band, flattened
        self._m = m
        rows = []
        for I in (1, m - 1):                                       # p prescribed at the edges
            rows += [(BAND + I - j) * m + j for j in range(max(0, I - BAND), min(m, I + BAND + 1))]
        self._dirichlet = np.array(rows)
        self._diag = np.array([BAND * m + 1, BAND * m + m - 1])

    def initial(self):
        y = np.zeros((self.n + 1, 2))
        y[0, 1], y[-1, 1] = -1.0, 1.0                              # the jump of p at t = 0
        return y.ravel()

    def residual_jacobian(self, y, yold, dt):
        """Residual of the backward-Euler step and its Jacobian, packed (ab[BAND + I − J, J])."""
        n, h, w, S, SS = self.n, self.h, self.w, self.S, self.SS
        Y, Yo = y.reshape(n + 1, 2), yold.reshape(n + 1, 2)
        u, p = Y[:, 0], Y[:, 1]
        nodal = lambda v: np.column_stack([v[:-1], v[1:]])        # (cells, 2 nodes)
        U, P = nodal(u), nodal(p)
        V, PD = (U - nodal(Yo[:, 0])) / dt, (P - nodal(Yo[:, 1])) / dt
        lam = 1.0 + (U[:, 1] - U[:, 0]) / h
        N = self.mu * self.h0 * (lam - lam ** -3)
        dN = self.mu * self.h0 * (1.0 + 3.0 * lam ** -4)
        pq = P @ S.T                                               # (cells, points)
        if self.xi or self.grad:
            Eq = self.E0 + self.grad * (self.Xq + U @ S.T)
            ft = self.fref + self.xi * Eq / self.eref
        else:
            Eq = np.full_like(pq, self.E0)
            ft = np.full_like(pq, self.fref)
        dft = self.xi * self.grad / self.eref
        Ti = self.zeta * (V @ self.mass) - w * ((ft * pq) @ S)     # ∫ (ζ u̇ − f̃ p) s_i  (cells, i)
        Mi = PD @ self.mass                                        # ∫ ṗ s_i
        g = (P[:, 1] - P[:, 0]) / h
        sgn = np.array([-1.0, 1.0])
        Di = (self.gamma * w / h) * Eq.sum(1)                      # ∫ γ E_s ψ_X = ±Di
        R = np.zeros((n + 1, 2))
        ru = sgn * N[:, None] + lam[:, None] * Ti
        rp = lam[:, None] * Mi + sgn * (self.kappa * g / lam + Di)[:, None]
        R[:-1, 0] += ru[:, 0]
        R[1:, 0] += ru[:, 1]
        R[:-1, 1] += rp[:, 0]
        R[1:, 1] += rp[:, 1]
        dlam = sgn / h                                             # ∂λ/∂u_j
        K = np.empty((n, 2, 2, 2, 2))                              # (cell, i, field row, j, field col)
        L = lam[:, None, None]
        pss = (pq @ SS).reshape(n, 2, 2)
        fss = (ft @ SS).reshape(n, 2, 2)
        K[:, :, 0, :, 0] = (sgn[:, None] * dlam[None, :] * dN[:, None, None] + Ti[:, :, None] * dlam[None, None, :]
                            + L * (self.zeta / dt * self.mass - dft * w * pss))
        K[:, :, 0, :, 1] = -L * w * fss
        K[:, :, 1, :, 0] = (Mi[:, :, None] * dlam[None, None, :]
                            - sgn[None, :, None] * (self.kappa * g / lam ** 2)[:, None, None] * dlam[None, None, :]
                            + sgn[None, :, None] * (self.gamma * w * self.grad / h))     # Σ_q s_j = 1
        K[:, :, 1, :, 1] = L * self.mass / dt + (self.kappa / lam / h)[:, None, None] * np.outer(sgn, sgn)
        ab = np.bincount(self._flat, weights=K.ravel(), minlength=(2 * BAND + 1) * self._m)
        ab[self._dirichlet] = 0.0
        ab[self._diag] = 1.0
        R[0, 1] = R[-1, 1] = 0.0
        return R.ravel(), ab.reshape(2 * BAND + 1, self._m)


def p1be_strip(n: int, dt: float, t_end=8 * HOUR, sample_every=HOUR, newton_rtol=1e-7, max_newton=20, **params):
    """P1 + backward Euler on n cells with fixed steps dt (dividing sample_every). Returns
    dict(times [s], disp_left, disp_right, wall, steps, newton, profile: (x, σ_xx) at cell centres)."""
    from scipy.linalg import solve_banded
    t0 = time.perf_counter()
    model = P1Strip(n, **params)
    y = model.initial()
    yprev = None
    steps = int(round(t_end / dt))
    per_sample = int(round(sample_every / dt))
    if abs(per_sample * dt - sample_every) > 1e-9 * sample_every or abs(steps * dt - t_end) > 1e-9 * t_end:
        raise ValueError(f"dt = {dt} s must divide the sampling interval and the end")
    times, left, right = [0.0], [0.0], [0.0]
    its_total = 0
    for k in range(1, steps + 1):
        yold = y
        y = 2 * y - yprev if yprev is not None else y.copy()       # linear predictor
        for it in range(max_newton):
            R, ab = model.residual_jacobian(y, yold, dt)
            d = solve_banded((BAND, BAND), ab, -R, overwrite_ab=True, overwrite_b=True, check_finite=False)
            y += d
            du, dp = np.abs(d[0::2]).max(), np.abs(d[1::2]).max()
            if du <= newton_rtol * max(1.0, np.abs(y[0::2]).max()) and dp <= newton_rtol:
                break
        else:
            raise RuntimeError(f"Newton did not converge at step {k}")
        its_total += it + 1
        yprev = yold
        if k % per_sample == 0:
            times.append(k * dt)
            left.append(y[0])
            right.append(y[-2])
    u = y[0::2]
    lam = 1.0 + np.diff(u) / model.h
    xc = 0.5 * (model.X[:-1] + model.X[1:] + u[:-1] + u[1:])
    sigma = model.mu * (lam ** 2 - lam ** -2)
    return {"times": np.array(times), "disp_left": np.array(left), "disp_right": np.array(right),
            "wall": time.perf_counter() - t0, "steps": steps, "newton": its_total, "dofs": 2 * (n + 1),
            "profile": np.column_stack([xc, 0.5 * (u[:-1] + u[1:]), sigma])}


def p1be_main(argv=None):
    """The peer as a whole process: run, write DIR/edges.csv and DIR/profile.csv, print a line."""
    import argparse
    import os
    ap = argparse.ArgumentParser(prog="peers.py p1be")
    ap.add_argument("--cells", type=int, default=250)
    ap.add_argument("--dt", type=float, default=60.0, help="time step [s]")
    ap.add_argument("--end", type=float, default=8.0, help="end time [h]")
    ap.add_argument("--out", default="p1be_out")
    ap.add_argument("--figures", action="store_true", help="also the edges over time and the final σ_xx (PNG)")
    a = ap.parse_args(argv)
    r = p1be_strip(a.cells, a.dt, t_end=a.end * HOUR)
    os.makedirs(a.out, exist_ok=True)
    np.savetxt(os.path.join(a.out, "edges.csv"), np.column_stack([r["times"] / HOUR, r["disp_left"], r["disp_right"]]),
               delimiter=",", header="t_h,disp_left_um,disp_right_um", comments="")
    np.savetxt(os.path.join(a.out, "profile.csv"), r["profile"], delimiter=",", header="x_um,u_um,sigma_xx_kPa",
               comments="")
    if a.figures:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.6))
        ax1.plot(r["times"] / HOUR, r["disp_right"], "o-", label="right edge")
        ax1.plot(r["times"] / HOUR, -r["disp_left"], "s--", label="left edge (mirrored)")
        ax1.set(xlabel="t [h]", ylabel="edge displacement [μm]")
        ax1.legend()
        ax2.plot(r["profile"][:, 0], r["profile"][:, 2], ".-", ms=3)
        ax2.set(xlabel="x [μm]", ylabel="σ_xx [kPa] (cell values)")
        fig.tight_layout()
        fig.savefig(os.path.join(a.out, "peer.png"), dpi=100)
        plt.close(fig)
    print(f"p1be: {a.cells} cells, dt {a.dt:g} s, {r['steps']} steps, {r['newton']} Newton iterations, "
          f"{r['wall']:.3f} s; right edge {r['disp_right'][-1]:.4f} um")
    return r


# ---------------------------------------------------------------------------------------------
# (b) finite differences + solve_ivp, analytic banded Jacobian, atol per variable
# ---------------------------------------------------------------------------------------------

class FDStrip:
    """The strip by finite differences: nodes X_i, stretches λ_k at the midpoints, half
    cells at the free edges (N = 0 there), p held at ∓1 at the edges (its rate is 0).
    State interleaved y = (u0, p0, u1, p1, …); rhs and its analytic Jacobian, node-block
    tridiagonal (packed band 3 + 3)."""

    def __init__(self, n, L=500.0, gamma=0.0, E0=20.0, grad=0.0, xi=XI, mu=MU, h0=H0, zeta=ZETA, fref=FREF,
                 eref=EREF, kappa=KAPPA):
        self.n, self.h = n, L / n
        self.X = np.linspace(-L / 2, L / 2, n + 1)
        self.gamma, self.E0, self.grad, self.xi = gamma, E0, grad, xi
        self.mu, self.h0, self.zeta, self.fref, self.eref, self.kappa = mu, h0, zeta, fref, eref, kappa
        self.wn = np.full(n + 1, self.h)
        self.wn[0] = self.wn[-1] = self.h / 2

    def initial(self):
        y = np.zeros((self.n + 1, 2))
        y[0, 1], y[-1, 1] = -1.0, 1.0
        return y.ravel()

    def _parts(self, y):
        n, h = self.n, self.h
        u, p = y[0::2], y[1::2]
        lam = 1.0 + np.diff(u) / h
        lam_n = np.empty(n + 1)
        lam_n[1:-1] = 0.5 * (lam[1:] + lam[:-1])
        lam_n[0], lam_n[-1] = lam[0], lam[-1]
        N = self.mu * self.h0 * (lam - lam ** -3)
        dNk = np.zeros(n + 1)
        dNk[:-1] += N
        dNk[1:] -= N
        x = self.X + u
        ft = self.fref + self.xi * (self.E0 + self.grad * x) / self.eref
        g = np.diff(p) / h
        q = self.kappa * g / lam + self.gamma * (self.E0 + self.grad * 0.5 * (x[1:] + x[:-1]))
        return u, p, lam, lam_n, N, dNk, ft, g, q

    def rhs(self, t, y):
        u, p, lam, lam_n, N, dNk, ft, g, q = self._parts(y)
        out = np.zeros((self.n + 1, 2))
        out[:, 0] = dNk / (self.wn * self.zeta * lam_n) + ft * p / self.zeta
        out[1:-1, 1] = np.diff(q) / self.h / lam_n[1:-1]
        return out.ravel()

    def jac_packed(self, t, y):
        n, h, z = self.n, self.h, self.zeta
        u, p, lam, lam_n, N, dNk, ft, g, q = self._parts(y)
        dN = self.mu * self.h0 * (1.0 + 3.0 * lam ** -4)
        B = {d: np.zeros((n + 1, 2, 2)) for d in (-1, 0, 1)}
        # ∂λ_n,i/∂u_{i+d}
        dln = {d: np.zeros(n + 1) for d in (-1, 0, 1)}
        dln[-1][1:-1], dln[1][1:-1] = -0.5 / h, 0.5 / h
        dln[0][0], dln[1][0] = -1.0 / h, 1.0 / h
        dln[-1][-1], dln[0][-1] = -1.0 / h, 1.0 / h
        # ∂(N_i − N_{i−1})/∂u_{i+d}
        ddN = {d: np.zeros(n + 1) for d in (-1, 0, 1)}
        ddN[-1][1:] = dN / h
        ddN[0][1:] -= dN / h
        ddN[0][:-1] -= dN / h
        ddN[1][:-1] = dN / h
        A = 1.0 / (self.wn * z * lam_n)
        for d in (-1, 0, 1):
            B[d][:, 0, 0] = A * (ddN[d] - dNk / lam_n * dln[d])
        B[0][:, 0, 0] += p * self.xi * self.grad / self.eref / z
        B[0][:, 0, 1] = ft / z
        # q_k = κ g_k/λ_k + γ E(x_mid,k): derivatives wrt u_k, u_{k+1}, p_k, p_{k+1}
        qu0 = self.kappa * g / (h * lam ** 2) + 0.5 * self.gamma * self.grad
        qu1 = -self.kappa * g / (h * lam ** 2) + 0.5 * self.gamma * self.grad
        qp0, qp1 = -self.kappa / (h * lam), self.kappa / (h * lam)
        pdot = np.zeros(n + 1)
        pdot[1:-1] = np.diff(q) / h / lam_n[1:-1]
        c = 1.0 / (h * lam_n)
        i = slice(1, n)          # interior rows: (q_i − q_{i−1}) c_i − pdot_i/λ_n,i ∂λ_n,i
        B[-1][i, 1, 0] = -qu0[:-1] * c[i] - pdot[i] / lam_n[i] * dln[-1][i]
        B[0][i, 1, 0] = (qu0[1:] - qu1[:-1]) * c[i]
        B[1][i, 1, 0] = qu1[1:] * c[i] - pdot[i] / lam_n[i] * dln[1][i]
        B[-1][i, 1, 1] = -qp0[:-1] * c[i]
        B[0][i, 1, 1] = (qp0[1:] - qp1[:-1]) * c[i]
        B[1][i, 1, 1] = qp1[1:] * c[i]
        return _pack_blocks(B, 2 * (n + 1))

    def jac_sparse(self, t, y):
        return _packed_to_sparse(self.jac_packed(t, y))


def fd_strip(n: int, rtol: float, atol_u: float | None = None, atol_p: float | None = None, method: str = "LSODA",
             t_end=8 * HOUR, sample_every=HOUR, **params):
    """The strip by finite differences + solve_ivp with the analytic banded Jacobian.

    atol per variable: displacements (μm, up to hundreds) and p (in [−1, 1]); by default
    rtol × 1 μm and rtol × 1e-2. Returns dict(times [s], disp_left, disp_right, wall, nfev, njev)."""
    from scipy.integrate import solve_ivp
    t0 = time.perf_counter()
    m = FDStrip(n, **params)
    atol = np.empty(2 * (n + 1))
    atol[0::2] = rtol * 1.0 if atol_u is None else atol_u
    atol[1::2] = rtol * 1e-2 if atol_p is None else atol_p
    kw = {"lband": BAND, "uband": BAND, "jac": m.jac_packed} if method == "LSODA" else {"jac": m.jac_sparse}
    t_eval = np.arange(0.0, t_end + 1, sample_every)
    sol = solve_ivp(m.rhs, (0.0, t_end), m.initial(), method=method, rtol=rtol, atol=atol, t_eval=t_eval, **kw)
    wall = time.perf_counter() - t0
    return {"times": sol.t, "disp_left": sol.y[0], "disp_right": sol.y[-2], "wall": wall, "nfev": int(sol.nfev),
            "njev": int(sol.njev), "success": bool(sol.success), "profile": None, "dofs": 2 * (n + 1)}


# ---------------------------------------------------------------------------------------------
# (c) scikit-fem: the membrane's assembly
# ---------------------------------------------------------------------------------------------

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

    from common import timed     # the suite's timing rule (here, not at import: see above)

    def residual_run():
        uw, udw = ib.interpolate(U), ib.interpolate(V)
        skfem.asm(residual, ib, u=uw, ud=udw)

    def jacobian_run():
        uw, udw = ib.interpolate(U), ib.interpolate(V)
        skfem.asm(jacobian, ib, u=uw, ud=udw)

    # a kept basis assembled again: one warm-up call each, as ours (common.membrane_assembly)
    res_s = timed(residual_run, repeat, warmup=1)[0]
    jac_s = timed(jacobian_run, repeat, warmup=1)[0]
    return {"dofs": int(ib.N), "residual_s": float(res_s), "jacobian_s": float(jac_s)}


if __name__ == "__main__":
    import sys
    if len(sys.argv) > 1 and sys.argv[1] == "p1be":
        p1be_main(sys.argv[2:])
    else:
        sys.exit("usage: python benchmarks/peers.py p1be [--cells N] [--dt S] [--end H] [--out DIR]")
