"""Evaluate fields (values and gradients) at arbitrary reference points, in parallel.

Each rank locates the points in its own cells (k nearest cell centroids, then a
barycentric test), evaluates there, and the results meet on rank 0 (the lowest rank
that holds a point wins, so every point is reported once).
"""
from __future__ import annotations

import numpy as np

from .fields import FieldLayout


class Probe:
    def __init__(self, layout: FieldLayout, points: np.ndarray, tol: float = 1e-9):
        self.layout = layout
        m = layout.mesh
        self.comm = m.comm
        P = np.asarray(points, float).reshape(-1, m.dim)
        self.points = P
        Xv = m.cell_vertex_coords()
        self.cell = np.full(len(P), -1)
        self.xi = np.zeros_like(P)
        if len(Xv):
            cent = Xv.mean(axis=1)
            if m.dim == 1:
                # intervals: the cell whose left end is the last at or below x, and its
                # neighbours (a point on a shared vertex); no k-d tree (scipy.spatial takes
                # 0.7 s to import, a third of a short run)
                order = np.argsort(Xv[:, :, 0].min(axis=1))
                left = Xv[order, :, 0].min(axis=1)
                i = np.clip(np.searchsorted(left, P[:, 0], side="right") - 1, 0, len(order) - 1)
                cand = order[np.clip(np.stack([i, i - 1, i + 1], axis=1), 0, len(order) - 1)]
                k = 3
            else:
                k = min(16, len(Xv))
                from scipy.spatial import cKDTree   # 0.3–0.7 s to import: only where needed
                _, cand = cKDTree(cent).query(P, k=k)
                cand = np.asarray(cand).reshape(len(P), k)
            J = np.transpose(Xv[:, 1:] - Xv[:, :1], (0, 2, 1))
            Jinv = np.linalg.inv(J)
            for j in range(k):
                c = cand[:, j]
                todo = self.cell < 0
                if not todo.any():
                    break
                xi = np.einsum("nij,nj->ni", Jinv[c], P - Xv[c, 0])
                bary = np.hstack([1 - xi.sum(axis=1, keepdims=True), xi])
                inside = todo & (bary >= -tol).all(axis=1)
                self.cell[inside] = c[inside]
                self.xi[inside] = xi[inside]
            self.Jinv = Jinv
        found = (self.cell >= 0).astype(int)
        # the lowest rank holding a point reports it
        ranks = np.where(found, self.comm.Get_rank(), self.comm.Get_size())
        from mpi4py import MPI
        owner = np.empty_like(ranks)
        self.comm.Allreduce(np.ascontiguousarray(ranks), owner, op=MPI.MIN)   # elementwise
        self.mine = owner == self.comm.Get_rank()
        self.missing = owner == self.comm.Get_size()

    def evaluate(self, U: np.ndarray, field: str):
        """Values (n, k) and reference gradients (n, k, d) at the points, on rank 0 (None elsewhere)."""
        lay = self.layout
        f = lay.fields[lay.index[field]]
        el = lay.elements[field]
        d = lay.mesh.dim
        idx = np.flatnonzero(self.mine)
        vals = np.zeros((len(idx), f.ncomp))
        grads = np.zeros((len(idx), f.ncomp, d))
        if len(idx):
            c = self.cell[idx]
            dofs = lay.cell_dofs[field][c]
            nb = dofs.shape[1] // f.ncomp
            Ue = U[dofs].reshape(len(idx), nb, f.ncomp)
            phi, dref = el.tabulate(self.xi[idx])               # (n, nb), (n, nb, d)
            vals[:] = np.einsum("nb,nbk->nk", phi, Ue)
            grads[:] = np.einsum("nbk,nbd->nkd", Ue, np.einsum("nbe,ned->nbd", dref, self.Jinv[c]))
        parts = self.comm.gather((idx, vals, grads), root=0)
        if self.comm.Get_rank() != 0:
            return None, None
        V = np.full((len(self.points), f.ncomp), np.nan)
        G = np.full((len(self.points), f.ncomp, d), np.nan)
        for i, v, g in parts:
            V[i], G[i] = v, g
        return V, G
