"""The generic mixed-field assembler: pointwise terms → residual vector and COO Jacobian.

Vectorised over cells × quadrature points: the only Python loops run over fields, terms
and g-blocks. Geometry is affine per simplex (P1 geometry), so reference-to-physical
gradient maps are per cell. The Jacobian's sparsity is fixed at set-up from the terms'
declared couplings and handed to PETSc once (`setPreallocationCOOLocal`); each Jacobian
is then one `setValuesCOO` call.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from petsc4py import PETSc

from .elements import quadrature
from .fields import FieldLayout
from .terms import Contribution, QuadState, Term

_EIN = {
    "g0": "cqkl,qb,qB->cbkBl",
    "g1": "cqkle,qb,cqBe->cbkBl",
    "g2": "cqkdl,cqbd,qB->cbkBl",
    "g3": "cqkdle,cqbd,cqBe->cbkBl",
}


class Assembler:
    def __init__(self, layout: FieldLayout, terms: Sequence[Term], quadrature_degree: int | None = None):
        self.layout = layout
        self.terms = list(terms)
        mesh = layout.mesh
        dim = mesh.dim
        maxdeg = max(f.degree for f in layout.fields)
        self.qdeg = quadrature_degree if quadrature_degree else 2 * maxdeg + 1
        q = quadrature(dim, self.qdeg)
        self.quad = q
        Xv = mesh.cell_vertex_coords()                       # (nc, dim+1, dim)
        J = np.transpose(Xv[:, 1:] - Xv[:, :1], (0, 2, 1))     # (nc, i, r) = dX_i/dξ_r
        self.detJ = np.linalg.det(J) if len(J) else np.zeros(0)
        Jinv = np.linalg.inv(J) if len(J) else np.zeros((0, dim, dim))  # (nc, r, i)
        self.Xq = Xv[:, None, 0, :] + np.einsum("cir,qr->cqi", J, q.points)
        self.wdet = np.abs(self.detJ)[:, None] * q.weights[None, :]   # (nc, nq)
        self.phi, self.dphi = {}, {}
        for f in layout.fields:
            phi, dref = layout.elements[f.name].tabulate(q.points)
            self.phi[f.name] = phi
            self.dphi[f.name] = np.einsum("qbr,cri->cqbi", dref, Jinv, optimize=True)
        self.nc = len(Xv)
        self.history: dict[str, np.ndarray] = {}
        for term in self.terms:
            self.history.update(term.initial_state((self.nc, len(q.weights))))
        self.trial_state: dict[str, np.ndarray] = {}
        self._setup_coo()
        self.dt = 0.0

    # -- sparsity ------------------------------------------------------------------------
    def couplings(self) -> list[tuple[str, str]]:
        pairs = set()
        for term in self.terms:
            pairs |= term.couplings()
        order = self.layout.index
        return sorted(pairs, key=lambda p: (order[p[0]], order[p[1]]))

    def _setup_coo(self):
        rows, cols = [], []
        self.pairs = self.couplings()
        for a, b in self.pairs:
            da, db = self.layout.cell_dofs[a], self.layout.cell_dofs[b]
            rows.append(np.broadcast_to(da[:, :, None], (self.nc, da.shape[1], db.shape[1])).ravel())
            cols.append(np.broadcast_to(db[:, None, :], (self.nc, da.shape[1], db.shape[1])).ravel())
        self.coo_rows = np.concatenate(rows).astype(PETSc.IntType) if rows else np.zeros(0, PETSc.IntType)
        self.coo_cols = np.concatenate(cols).astype(PETSc.IntType) if cols else np.zeros(0, PETSc.IntType)

    def create_matrix(self) -> PETSc.Mat:
        lay = self.layout
        comm = lay.mesh.dm.getComm()
        A = PETSc.Mat().create(comm=comm)
        A.setSizes(((lay.nowned, lay.nglobal), (lay.nowned, lay.nglobal)))
        A.setType(PETSc.Mat.Type.AIJ)
        A.setLGMap(lay.lgmap, lay.lgmap)
        A.setPreallocationCOOLocal(self.coo_rows, self.coo_cols)
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        return A

    # -- interpolation -------------------------------------------------------------------
    def state(self, t: float, U: np.ndarray, Udot: np.ndarray | None) -> QuadState:
        vals, grads, rates = {}, {}, {}
        lay = self.layout
        for f in lay.fields:
            dofs = lay.cell_dofs[f.name]
            nb = dofs.shape[1] // f.ncomp
            Ue = U[dofs].reshape(self.nc, nb, f.ncomp)
            vals[f.name] = np.einsum("qb,cbk->cqk", self.phi[f.name], Ue)
            grads[f.name] = np.einsum("cqbd,cbk->cqkd", self.dphi[f.name], Ue, optimize=True)
            if Udot is not None:
                rates[f.name] = np.einsum("qb,cbk->cqk", self.phi[f.name], Udot[dofs].reshape(self.nc, nb, f.ncomp))
            else:
                rates[f.name] = np.zeros_like(vals[f.name])
        return QuadState(t=t, X=self.Xq, values=vals, grads=grads, rates=rates, dt=self.dt,
                         history=self.history)

    def contributions(self, s: QuadState, jacobian: bool) -> Contribution:
        total = Contribution()
        for term in self.terms:
            total.merge(term.evaluate(s, jacobian))
        return total

    # -- residual ------------------------------------------------------------------------
    def residual(self, t: float, U: np.ndarray, Udot: np.ndarray | None) -> np.ndarray:
        """Local residual array (ghost rows included, to be summed by localToGlobal)."""
        s = self.state(t, U, Udot)
        c = self.contributions(s, jacobian=False)
        self.trial_state = c.state
        out = np.zeros(self.layout.nlocal)
        w = self.wdet
        for f in self.layout.fields:
            name = f.name
            if name not in c.f0 and name not in c.f1:
                continue
            nb = self.phi[name].shape[1]
            R = np.zeros((self.nc, nb, f.ncomp))
            if name in c.f0:
                R += np.einsum("cqk,qb->cbk", c.f0[name] * w[:, :, None], self.phi[name])
            if name in c.f1:
                R += np.einsum("cqkd,cqbd->cbk", c.f1[name] * w[:, :, None, None], self.dphi[name], optimize=True)
            out += np.bincount(self.layout.cell_dofs[name].ravel(), weights=R.ravel(), minlength=self.layout.nlocal)
        return out

    # -- Jacobian ------------------------------------------------------------------------
    def jacobian_values(self, t: float, U: np.ndarray, Udot: np.ndarray | None, shift: float) -> np.ndarray:
        s = self.state(t, U, Udot)
        c = self.contributions(s, jacobian=True)
        w = self.wdet
        vals = []
        for a, b in self.pairs:
            na = self.layout.cell_dofs[a].shape[1]
            nb = self.layout.cell_dofs[b].shape[1]
            K = np.zeros((self.nc, na, nb))
            blocks = dict(c.g.get((a, b), {}))
            for blk, arr in c.gt.get((a, b), {}).items():
                blocks[blk] = blocks[blk] + shift * arr if blk in blocks else shift * arr
            for blk, arr in blocks.items():
                wa = arr * w.reshape(w.shape + (1,) * (arr.ndim - 2))
                opa = self.phi[a] if blk in ("g0", "g1") else self.dphi[a]
                opb = self.phi[b] if blk in ("g0", "g2") else self.dphi[b]
                K += np.einsum(_EIN[blk], wa, opa, opb, optimize=True).reshape(self.nc, na, nb)
            vals.append(K.ravel())
        return np.concatenate(vals) if vals else np.zeros(0)

    # -- internal variables --------------------------------------------------------------
    def commit(self) -> None:
        """Accept the internal variables of the last residual evaluation (after a step)."""
        for k, v in self.trial_state.items():
            self.history[k] = v.copy()

    def integrate(self, fn, U: np.ndarray) -> np.ndarray:
        """∫ fn(QuadState) dX over the local cells; fn returns (nc, nq, ...)."""
        s = self.state(0.0, U, None)
        v = fn(s)
        return np.einsum("cq...,cq->...", v, self.wdet)
