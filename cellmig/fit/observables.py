"""The fitted quantities of a state (the history.csv columns) and their derivatives.

Values are computed exactly as cellmig.model.diagnostics.summary computes them (a test checks
that they equal history.csv). For a derivative the location of an extreme is frozen where it
is in the unperturbed state — the edge node of x_min / x_max, the quadrature point of
σ_xx,max — and the directional derivative dg/dU·s is taken on the frozen quantity with a
five-point stencil in ε along s. That is exact for the extents (linear in U) and has a
truncation error O((ε|s|)^4) ≈ 1e-13 for the centroid and σ_xx (ε|s|∞ = 1e-3 μm of
displacement). A σ_xx profile at given current positions x is the linear interpolant between
the cell-average σ_xx at the two cell centres (current positions) that bracket x (the
bracket frozen for the derivative): P1 stress is constant per cell, and the interpolant is
what keeps the value smooth while cells move past x. Every function is collective: every rank calls it, every rank gets the same
numbers.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from cellmig.model import diagnostics
from cellmig.model import mechanics

CURVE_COLUMNS = {"x_min": "um", "x_max": "um", "x_centroid": "um", "sigma_xx_max": "kPa"}
STENCIL = ((-2.0, 1.0 / 12), (-1.0, -8.0 / 12), (1.0, 8.0 / 12), (2.0, -1.0 / 12))   # f'(0) ≈ Σ w f(c ε)/ε
STEP = 1e-3     # ε |s|∞: the size of the state perturbation of a directional derivative


def _pick(comm, value: float, pos, index, big: bool, rtol: float = 1e-9):
    """The extreme over all ranks with diagnostics' tie rule (values within rtol: the smallest
    position wins, then the lowest rank): (rank, index) of the winner."""
    cands = comm.allgather((value, tuple(pos), comm.Get_rank(), index))
    vals = [c[0] for c in cands if c[3] is not None]
    best = max(vals) if big else min(vals)
    ties = [c for c in cands if c[3] is not None and abs(c[0] - best) <= rtol * max(abs(best), 1e-300)]
    c = min(ties, key=lambda c: (c[1], c[2]))
    return c[2], c[3]


class Observer:
    """The history.csv columns `columns` of a Simulation's local states."""

    def __init__(self, sim, columns, profile_x=None):
        """`profile_x`: current positions (μm) where σ_xx along the strip is observed; their
        values follow the columns' in every output."""
        unknown = [c for c in columns if c not in CURVE_COLUMNS]
        if unknown:
            raise ValueError(f"unknown observable(s) {unknown}; known: {', '.join(CURVE_COLUMNS)}")
        if not sim.mechanics:
            raise ValueError("a fit needs the mechanics on (model.mechanics: true): the observables are extents "
                             "and stresses")
        self.sim, self.columns = sim, list(columns)
        self.comm = sim.mesh.comm
        self.idx, self.Xn, _ = sim.layout.field_slices_of_local("u")
        self.profile_x = np.zeros(0) if profile_x is None else np.asarray(profile_x, float)
        if len(self.profile_x) and sim.parts.reduction.summary_axes != "x":
            raise ValueError("σ_xx profiles are fitted for reductions reported along x alone (the strip, the axisymmetric "
                             "island) only so far; fit the history columns")
        self.size = len(self.columns) + len(self.profile_x)

    # -- raw local quantities ---------------------------------------------------------------
    def _edge_x(self, U):
        return self.Xn[:, 0] + U[self.idx[:, 0]]

    def _sigma(self, U):
        sig, _, xs = mechanics.cauchy_at_points(self.sim, U)
        return sig[..., 0, 0], xs

    def _centroid_parts(self, U):
        sim = self.sim
        a = sim.problem.assembler
        s = a.state(0.0, U, None)
        m = diagnostics.contact_measure(sim.parts, s)
        xq = s.X[..., 0] + s.values["u"][..., 0]
        return np.array([float((xq * m * s.weights).sum()), float((m * s.weights).sum())])

    def _cell_profile(self, U):
        """(current cell centres, cell-average σ_xx) of every cell, sorted along x, on every rank."""
        sig, s, xs = mechanics.cauchy_at_points(self.sim, U)
        w = s.weights / s.weights.sum(axis=1, keepdims=True)
        xc = (xs[..., 0] * w).sum(axis=1)
        sc = (sig[..., 0, 0] * w).sum(axis=1)
        Xc = (s.X[..., 0] * w).sum(axis=1)          # reference centres: the same cell on every rank
        allx = np.concatenate(self.comm.allgather(Xc))
        X, first = np.unique(allx, return_index=True)
        xc = np.concatenate(self.comm.allgather(xc))[first]
        sc = np.concatenate(self.comm.allgather(sc))[first]
        return xc, sc

    def _profile(self, U, brackets):
        """σ_xx at profile_x: linear between the two cell centres that bracket each point
        (`brackets`: index of the left one, frozen for derivatives; the end pairs extrapolate)."""
        xc, sc = self._cell_profile(U)
        k = brackets
        w = (self.profile_x - xc[k]) / (xc[k + 1] - xc[k])
        return (1 - w) * sc[k] + w * sc[k + 1]

    def _brackets(self, U):
        xc, _ = self._cell_profile(U)
        if len(xc) < 2:
            raise ValueError("a σ_xx profile needs at least two cells")
        return np.clip(np.searchsorted(xc, self.profile_x) - 1, 0, len(xc) - 2)

    # -- the extremes' locations -------------------------------------------------------------
    def locate(self, U) -> dict:
        """Where each extreme is now: column -> (owner rank, local index)."""
        where = {}
        for col in self.columns:
            if col in ("x_min", "x_max"):
                x = self._edge_x(U)
                big = col == "x_max"
                if len(x):
                    i = int(np.argmax(x) if big else np.argmin(x))
                    # the smallest position among local ties, as diagnostics does
                    tie = np.flatnonzero(np.abs(x - x[i]) <= 1e-9 * max(abs(x[i]), 1e-300))
                    i = int(tie[np.lexsort(self.Xn[tie].T[::-1])[0]]) if len(tie) > 1 else i
                    where[col] = _pick(self.comm, float(x[i]), self.Xn[i] + U[self.idx[i]], i, big)
                else:
                    where[col] = _pick(self.comm, -np.inf if big else np.inf, (np.inf,), None, big)
            elif col == "sigma_xx_max":
                sxx, xs = self._sigma(U)
                v = sxx.reshape(-1)
                if v.size:
                    best = v.max()
                    tie = np.flatnonzero(np.abs(v - best) <= 1e-9 * max(abs(best), 1e-300))
                    P = xs.reshape(len(v), -1)[tie]
                    i = int(tie[np.lexsort(P.T[::-1])[0]])
                    where[col] = _pick(self.comm, float(v[i]), P[np.flatnonzero(tie == i)[0]], i, True)
                else:
                    where[col] = _pick(self.comm, -np.inf, (np.inf,), None, True)
        if len(self.profile_x):
            where["profile"] = self._brackets(U)
        return where

    # -- values at frozen locations ----------------------------------------------------------
    def values(self, U, where: dict) -> np.ndarray:
        """The columns of state U with the extremes taken at `where` (collective)."""
        rank = self.comm.Get_rank()
        out = np.zeros(len(self.columns))
        cent = None
        for k, col in enumerate(self.columns):
            if col in ("x_min", "x_max"):
                r, i = where[col]
                out[k] = float(self._edge_x(U)[i]) if r == rank else 0.0
            elif col == "sigma_xx_max":
                r, i = where[col]
                out[k] = float(self._sigma(U)[0].reshape(-1)[i]) if r == rank else 0.0
            elif col == "x_centroid":
                cent = k
        tot = np.zeros_like(out)
        self.comm.Allreduce(out, tot, op=MPI.SUM)
        if cent is not None:
            nd = np.zeros(2)
            self.comm.Allreduce(self._centroid_parts(U), nd, op=MPI.SUM)
            tot[cent] = nd[0] / nd[1]
        if len(self.profile_x):
            tot = np.concatenate([tot, self._profile(U, where["profile"])])
        return tot

    def derivative(self, U, S: np.ndarray, where: dict) -> np.ndarray:
        """dg/dU · S for each local direction S[:, j]: (ncolumns, ndirections)."""
        out = np.zeros((self.size, S.shape[1]))
        for j in range(S.shape[1]):
            s = S[:, j]
            norm = self.comm.allreduce(float(np.abs(s).max()) if s.size else 0.0, op=MPI.MAX)
            if norm == 0.0:
                continue
            eps = STEP / norm
            for c, w in STENCIL:
                out[:, j] += w * self.values(U + c * eps * s, where)
            out[:, j] /= eps
        return out

    def explicit(self, U, where: dict, variants) -> np.ndarray:
        """∂g/∂θ at fixed U for parameters that enter the stress directly (the material's):
        variants[j] = [(parts at θ + c h, weight / h) for the stencil], or None."""
        out = np.zeros((self.size, len(variants)))
        keep = self.sim.parts
        try:
            for j, var in enumerate(variants):
                if var is None:
                    continue
                for parts, w in var:
                    self.sim.parts = parts
                    out[:, j] += w * self.values(U, where)
        finally:
            self.sim.parts = keep
        return out
