"""The generic mixed-field assembler: pointwise terms → residual vector and COO Jacobian.

Vectorised over cells × quadrature points: the only Python loops run over fields, terms
and g-blocks. Geometry is affine per simplex (P1 geometry), so reference-to-physical
gradient maps are per cell. The Jacobian's sparsity is fixed at set-up from the terms'
declared couplings and handed to PETSc once (`setPreallocationCOOLocal`); each Jacobian
is then one `setValuesCOO` call.
"""
from __future__ import annotations

import copy

from typing import Sequence

import numpy as np
from petsc4py import PETSc

from .elements import quadrature
from .fields import FieldLayout
from .line_kernels import LineKernels
from .terms import Contribution, Factored, QuadState, Term, check_declared



def _at_points(phi: np.ndarray, Ue: np.ndarray) -> np.ndarray:
    """Σ_b φ_qb U_cbk: (nc, nq, k), as one GEMM over all cells (faster here than einsum)."""
    nc, nb, k = Ue.shape
    out = phi @ Ue.transpose(1, 0, 2).reshape(nb, nc * k)
    return out.reshape(len(phi), nc, k).transpose(1, 0, 2)


class _Rule:
    """One quadrature rule on every local cell: points, weights·|det J|, basis tables."""

    def __init__(self, layout: FieldLayout, degree: int, Xv, J, detJ, Jinv):
        q = quadrature(layout.mesh.dim, degree)
        self.degree, self.quad = degree, q
        self.Xq = Xv[:, None, 0, :] + np.einsum("cir,qr->cqi", J, q.points)
        self.wdet = np.abs(detJ)[:, None] * q.weights[None, :]   # (nc, nq)
        self.phi, self.dphi = {}, {}
        for f in layout.fields:
            phi, dref = layout.elements[f.name].tabulate(q.points)
            self.phi[f.name] = phi
            # contiguous: batched matmuls over (cells, points) with it are much slower otherwise
            self.dphi[f.name] = np.ascontiguousarray(np.einsum("qbr,cri->cqbi", dref, Jinv, optimize=True))
        self._dl: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.kron_cache: dict = {}   # element matrices of factored parts that do not vary (Assembler._kron)
        self._chunks: dict = {}

    def chunk(self, cells: slice) -> "_Rule":
        """The rule on a chunk of consecutive cells (views of the tables; cached)."""
        key = (cells.start, cells.stop)
        if key == (0, len(self.wdet)):
            return self
        if key not in self._chunks:
            layouts = {k: self.grad_layouts(k) for k in self.dphi}
            self._chunks[key] = copy.copy(self).restricted_to(cells, layouts)
        return self._chunks[key]

    def restricted_to(self, cells: slice, layouts: dict) -> "_Rule":
        """This (shallow) copy made the rule of the chunk `cells`: the per-cell tables become
        views, the basis tables stay shared; layouts: the full rule's grad_layouts."""
        self.Xq, self.wdet = self.Xq[cells], self.wdet[cells]
        self.dphi = {k: d[cells] for k, d in self.dphi.items()}
        self._dl = {k: (a[cells], b[cells]) for k, (a, b) in layouts.items()}
        self.kron_cache, self._chunks = {}, {}
        return self

    def grad_layouts(self, name):
        """dphi as (c, q·d, b) and (c, b, q·d): the two matmul layouts (built lazily, cached)."""
        if name not in self._dl:
            dp = self.dphi[name]
            nc, nq, nb, d = dp.shape
            self._dl[name] = (np.ascontiguousarray(dp.transpose(0, 1, 3, 2).reshape(nc, nq * d, nb)),
                              np.ascontiguousarray(dp.transpose(0, 2, 1, 3).reshape(nc, nb, nq * d)))
        return self._dl[name]


class Assembler:
    """Residual and Jacobian of a list of terms on a field layout.

    Terms are grouped by the quadrature they need: the problem's rule (exact to degree 2p by
    default), or a cheaper one where a term says its integrand allows it (e.g. hyperelastic
    stress of P1 fields: constant per cell, exact with one point). Each group is evaluated
    on its own rule; the contributions add up.
    """

    def __init__(self, layout: FieldLayout, terms: Sequence[Term], quadrature_degree: int | None = None):
        self.layout = layout
        self.terms = list(terms)
        mesh = layout.mesh
        dim = mesh.dim
        maxdeg = max(f.degree for f in layout.fields)
        # 2p is exact for the mass-like terms (P_p × P_p) and enough for the optimal rates
        self.qdeg = quadrature_degree if quadrature_degree else 2 * maxdeg
        Xv = mesh.cell_vertex_coords()                       # (nc, dim+1, dim)
        J = np.transpose(Xv[:, 1:] - Xv[:, :1], (0, 2, 1))     # (nc, i, r) = dX_i/dξ_r
        self.detJ = np.linalg.det(J) if len(J) else np.zeros(0)
        Jinv = np.linalg.inv(J) if len(J) else np.zeros((0, dim, dim))  # (nc, r, i)
        self.nc = len(Xv)
        degrees = {f.name: f.degree for f in layout.fields}
        rules: dict[int, _Rule] = {}
        groups: dict[int, list[Term]] = {}
        from .facets import FacetRule
        self.facet_groups = []
        by_region: dict[str, list[Term]] = {}
        for term in self.terms:
            if getattr(term, "region", None):
                by_region.setdefault(term.region, []).append(term)
        for region, ts in sorted(by_region.items()):
            self.facet_groups.append((FacetRule(layout, region, self.qdeg, Jinv), ts))
        for term in self.terms:
            if getattr(term, "region", None):
                continue
            want = term.quadrature_degree(degrees)   # exact for that term: never less accurate
            deg = self.qdeg if want is None else max(min(int(want), self.qdeg), 1)
            groups.setdefault(deg, []).append(term)
        for deg in sorted(set(groups) | {self.qdeg}):
            rules[deg] = _Rule(layout, deg, Xv, J, self.detJ, Jinv)
        self.main = rules[self.qdeg]
        self.groups = [(rules[d], ts) for d, ts in sorted(groups.items())]
        # the main rule's tables, for diagnostics and output
        self.quad, self.Xq, self.wdet = self.main.quad, self.main.Xq, self.main.wdet
        self.phi, self.dphi = self.main.phi, self.main.dphi
        self.internal: dict[str, np.ndarray] = {}
        for rule, ts in self.groups:
            for term in ts:
                self.internal.update(term.initial_internal((self.nc, len(rule.quad.weights))))
        self.trial_internal: dict[str, np.ndarray] = {}
        self._checked: set = set()       # (id(term), jacobian) whose contribution passed check_declared
        self._line_residual_checked = False     # every term's residual on the 1D path (_residual_line)
        self.pairs = self.couplings()
        self._pairset = set(self.pairs)
        # 1D meshes: reference tables and plain GEMMs (core/line_kernels.py)
        self.line = LineKernels(self, Jinv) if dim == 1 and self.line_kernels else None
        self._setup_coo()
        self.dt = 0.0
        self._factor_memo: dict = {}

    #: use core/line_kernels.py on 1D meshes (False: the general path, for comparisons)
    line_kernels = True

    # -- sparsity ------------------------------------------------------------------------
    def couplings(self) -> list[tuple[str, str]]:
        pairs = set()
        for term in self.terms:
            pairs |= term.couplings()
        order = self.layout.index
        return sorted(pairs, key=lambda p: (order[p[0]], order[p[1]]))

    def _setup_coo(self):
        if self.line is not None:
            rows, cols = self.line.coo_pattern()
            self.coo_rows, self.coo_cols = rows.astype(PETSc.IntType), cols.astype(PETSc.IntType)
            return
        rows, cols = [], []
        for a, b in self.pairs:
            da, db = self.layout.cell_dofs[a], self.layout.cell_dofs[b]
            rows.append(np.broadcast_to(da[:, :, None], (self.nc, da.shape[1], db.shape[1])).ravel())
            cols.append(np.broadcast_to(db[:, None, :], (self.nc, da.shape[1], db.shape[1])).ravel())
        self.coo_rows = np.concatenate(rows).astype(PETSc.IntType) if rows else np.zeros(0, PETSc.IntType)
        self.coo_cols = np.concatenate(cols).astype(PETSc.IntType) if cols else np.zeros(0, PETSc.IntType)

    @property
    def nvalues(self) -> int:
        """The number of COO values of a Jacobian (setValuesCOO's array)."""
        return len(self.coo_rows)

    def create_matrix(self) -> PETSc.Mat:
        lay = self.layout
        comm = lay.mesh.dm.getComm()
        A = PETSc.Mat().create(comm=comm)
        A.setSizes(((lay.nowned, lay.nglobal), (lay.nowned, lay.nglobal)))
        A.setType(PETSc.Mat.Type.AIJ)
        A.setLGMap(lay.lgmap, lay.lgmap)
        # copies: petsc4py maps the arrays it is given to global indices in place, and a second
        # matrix from the mapped ones would be wrong
        A.setPreallocationCOOLocal(self.coo_rows.copy(), self.coo_cols.copy())
        A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, True)
        return A

    # -- interpolation -------------------------------------------------------------------
    def state(self, t: float, U: np.ndarray, Udot: np.ndarray | None, rule: _Rule | None = None,
              cells: slice | None = None) -> QuadState:
        """The fields at the points of `rule` (of the chunk of cells `cells`: then `rule` is
        already that chunk's, see _Rule.chunk)."""
        rule = rule or self.main
        if self.line is not None and (cells is None or (cells.start == 0 and cells.stop == self.nc)):
            vals, grads, rates = self.line.fields_at(rule, U, Udot)
            return QuadState(t=t, X=rule.Xq, values=vals, grads=grads, rates=rates, dt=self.dt,
                             internal=self.internal, weights=rule.wdet)
        cells = cells or slice(0, self.nc)
        vals, grads, rates = {}, {}, {}
        lay = self.layout
        nq, d = len(rule.quad.weights), lay.mesh.dim
        nc = rule.wdet.shape[0]
        for f in lay.fields:
            dofs = lay.cell_dofs[f.name][cells]
            nb = dofs.shape[1] // f.ncomp
            Ue = U[dofs].reshape(nc, nb, f.ncomp)
            phi = rule.phi[f.name]
            vals[f.name] = _at_points(phi, Ue)
            dqb, _ = rule.grad_layouts(f.name)
            grads[f.name] = np.matmul(dqb, Ue).reshape(nc, nq, d, f.ncomp).transpose(0, 1, 3, 2)
            if Udot is not None:
                rates[f.name] = _at_points(phi, Udot[dofs].reshape(nc, nb, f.ncomp))
            else:
                rates[f.name] = np.zeros_like(vals[f.name])
        internal = self.internal if nc == self.nc else {k: v[cells] for k, v in self.internal.items()}
        return QuadState(t=t, X=rule.Xq, values=vals, grads=grads, rates=rates, dt=self.dt,
                         internal=internal, weights=rule.wdet)

    #: cells per chunk of the residual and Jacobian: the (cells × points) temporaries of a
    #: chunk stay in cache, and the peak memory is that of a chunk (the chunk sizes tried:
    #: docs/solvers.md, "Numbers behind the code")
    chunk_cells = 1024

    def _cell_chunks(self):
        n = max(int(self.chunk_cells), 1)
        return [slice(i, min(i + n, self.nc)) for i in range(0, max(self.nc, 1), n)]

    def _check(self, term, c: Contribution, jacobian: bool) -> None:
        """check_declared on a term's first residual and first Jacobian contribution: never a
        silently dropped block (a term's blocks do not change from call to call)."""
        key = (id(term), jacobian)
        if key not in self._checked:
            check_declared(term, c)
            self._checked.add(key)

    def contributions(self, s: QuadState, terms, jacobian: bool) -> Contribution:
        total = Contribution()
        for term in terms:
            c = term.evaluate(s, jacobian)
            self._check(term, c, jacobian)
            total.merge(c)
        return total

    # -- residual ------------------------------------------------------------------------
    def residual(self, t: float, U: np.ndarray, Udot: np.ndarray | None) -> np.ndarray:
        """Local residual array (ghost rows included, to be summed by localToGlobal)."""
        if self.line is not None:
            return self._residual_line(t, U, Udot)
        out = np.zeros(self.layout.nlocal)
        self.trial_internal = {}
        for full, terms in self.groups:
            for cells in self._cell_chunks():
                rule = full.chunk(cells)
                nc = rule.wdet.shape[0]
                s = self.state(t, U, Udot, rule, cells)
                c = self.contributions(s, terms, jacobian=False)
                for k, v in c.internal.items():
                    if k not in self.trial_internal:
                        self.trial_internal[k] = np.empty((self.nc,) + v.shape[1:])
                    self.trial_internal[k][cells] = v
                w = rule.wdet
                nq = len(rule.quad.weights)
                for f in self.layout.fields:
                    name = f.name
                    if name not in c.f0 and name not in c.f1:
                        continue
                    nb = rule.phi[name].shape[1]
                    R = np.zeros((nc, nb, f.ncomp))
                    if name in c.f0:   # Σ_q φ_qb (w f0)_cqk, one GEMM over the chunk's cells
                        f0w = (c.f0[name] * w[:, :, None]).transpose(1, 0, 2).reshape(nq, -1)
                        R += (rule.phi[name].T @ f0w).reshape(nb, nc, f.ncomp).transpose(1, 0, 2)
                    if name in c.f1:
                        f1 = np.broadcast_to(c.f1[name], (nc, nq, f.ncomp, s.dim)) * w[:, :, None, None]
                        _, dbq = rule.grad_layouts(name)
                        R += np.matmul(dbq, f1.transpose(0, 1, 3, 2).reshape(nc, nq * s.dim, f.ncomp))
                    out += np.bincount(self.layout.cell_dofs[name][cells].ravel(), weights=R.ravel(),
                                       minlength=self.layout.nlocal)
        for frule, terms in self.facet_groups:
            s = frule.state(self.layout, t, U, Udot, self.dt, self.internal)
            frule.residual(self.layout, self.contributions(s, terms, jacobian=False), out)
        return out

    # -- Jacobian ------------------------------------------------------------------------
    def _block(self, rule: _Rule, blk: str, arr: np.ndarray, a: str, b: str, nk: int, nl: int):
        """Element matrix (c, nb_a, nk, nb_b, nl) of one weighted g-block.

        Compact forms (same number of components on both sides): g0 of shape (c, q) is
        s δ_kl; g3 of shape (c, q, d, d) is δ_kl G_de. They cost a fraction of the full ones.
        """
        nc, nq, d = rule.wdet.shape[0], len(rule.quad.weights), self.layout.mesh.dim
        pa, pb = rule.phi[a], rule.phi[b]
        na, nb = pa.shape[1], pb.shape[1]
        compact = (blk == "g0" and arr.ndim == 2) or (blk == "g3" and arr.ndim == 4)
        if compact:
            if blk == "g0":
                M = np.einsum("qb,qB->qbB", pa, pb).reshape(nq, na * nb)
                Ks = (arr @ M).reshape(nc, na, nb)
            else:
                T = np.matmul(arr.reshape(nc * nq, d, d), rule.dphi[b].reshape(nc * nq, nb, d).transpose(0, 2, 1))
                Ks = np.matmul(rule.grad_layouts(a)[1], T.reshape(nc, nq * d, nb))
            K = np.zeros((nc, na, nk, nb, nl))
            for k in range(nk):
                K[:, :, k, :, k] = Ks
            return K
        arr = np.broadcast_to(arr, {"g0": (nc, nq, nk, nl), "g1": (nc, nq, nk, nl, d),
                                    "g2": (nc, nq, nk, d, nl), "g3": (nc, nq, nk, d, nl, d)}[blk])
        if blk == "g0":
            M = np.einsum("qb,qB->qbB", pa, pb).reshape(nq, na * nb)
            K = np.matmul(arr.transpose(0, 2, 3, 1).reshape(nc, nk * nl, nq), M)     # (c, kl, bB)
            return K.reshape(nc, nk, nl, na, nb).transpose(0, 3, 1, 4, 2)
        if blk == "g1":   # test value, trial gradient
            T = np.matmul(arr.reshape(nc * nq, nk * nl, d), rule.dphi[b].reshape(nc * nq, nb, d).transpose(0, 2, 1))
            T = T.reshape(nc, nq, nk * nl * nb).transpose(0, 2, 1)                   # (c, klB, q)
            K = np.matmul(T, pa)                                                      # (c, klB, b)
            return K.reshape(nc, nk, nl, nb, na).transpose(0, 4, 1, 3, 2)
        if blk == "g2":   # test gradient, trial value
            arr2 = arr.transpose(0, 1, 3, 2, 4)                                       # (c, q, d, k, l)
            T = np.einsum("cqdx,qB->cqdxB", arr2.reshape(nc, nq, d, nk * nl), pb)    # (c,q,d,kl,B)
            K = np.matmul(rule.grad_layouts(a)[1], T.reshape(nc, nq * d, nk * nl * nb))
            return K.reshape(nc, na, nk, nl, nb).transpose(0, 1, 2, 4, 3)
        # g3: contract the trial gradient first, then the test gradient
        T = np.matmul(arr.reshape(nc * nq, nk * d * nl, d), rule.dphi[b].reshape(nc * nq, nb, d).transpose(0, 2, 1))
        T = T.reshape(nc, nq, nk, d, nl, nb).transpose(0, 1, 3, 2, 4, 5).reshape(nc, nq * d, nk * nl * nb)
        K = np.matmul(rule.grad_layouts(a)[1], T)
        return K.reshape(nc, na, nk, nl, nb).transpose(0, 1, 2, 4, 3)

    def _factored(self, rule: _Rule, items, a: str, b: str, K: np.ndarray) -> None:
        """Add the element matrices of a pair's factored blocks [(Factored, scale)] to K
        (c, nb_a, nk, nb_b, nl).

        outer parts (g1, g2, g3): K_bkcl = Σ_q w s T_bk T'_cl, with the test factor T (the
        basis value or gradient times a) and the trial factor T' (times b). Parts that share
        their trial factor (e.g. every term's ∂m/∂F) add their test factors first; the
        groups are stacked over the points: one batched matmul of (na·nk × Σ nq) by
        (Σ nq × nb·nl) for all of them. swap parts: the same with a and b exchanged between
        the sides, then the components transposed. kron parts: see _kron.
        """
        nc, nq = rule.wdet.shape
        na, nb = rule.phi[a].shape[1], rule.phi[b].shape[1]
        nk, nl = K.shape[2], K.shape[4]
        w = rule.wdet
        da, db = rule.dphi[a], rule.dphi[b]
        pa, pb = rule.phi[a], rule.phi[b]

        memo = self._factor_memo

        def grad_times(dphi, f):          # Σ_d ∇φ_b,d f_kd: (c, q, nb, k), once per (basis, factor)
            key = (id(dphi), id(f))
            if key not in memo:
                memo[key] = (np.matmul(dphi, np.swapaxes(f, -1, -2)), f)   # f kept: its id stays unique
            return memo[key][0]

        groups: dict = {}                 # (kind, trial side, id(trial factor)) -> [Σ w s T, T']
        order: list = []
        for F, scale in items:
            for kind, sc, fa, fb in F.parts:
                ws = scale * w if sc is None else (scale * w) * sc
                if kind == "kron":
                    self._kron(rule, a, b, fa, fb, sc, ws, scale, K)
                    continue
                if kind == "swap":        # g3[k,d,l,e] = a[k,e] b[l,d]: test ∇φ·b_l, trial ∇φ·a_k
                    key, test, trial = ("swap", "grad", id(fa)), (da, fb), (db, fa)
                elif F.block == "g1":     # a[k] b[l,e]: test value, trial gradient
                    key, test, trial = ("outer", "grad", id(fb)), (pa, fa), (db, fb)
                elif F.block == "g2":     # a[k,d] b[l]: test gradient, trial value
                    key, test, trial = ("outer", "value", id(fb)), (da, fa), (pb, fb)
                else:                     # a[k,d] b[l,e]
                    key, test, trial = ("outer", "grad", id(fb)), (da, fa), (db, fb)
                T = (pa[None, :, :, None] * test[1][..., None, :] if test[0] is pa
                     else grad_times(*test))
                if key in groups:
                    groups[key][0].append((T, ws))
                    continue
                Tp = (pb[None, :, :, None] * trial[1][..., None, :] if trial[0] is pb
                      else grad_times(*trial))
                groups[key] = [[(T, ws)], Tp]
                order.append(key)
        for kind in ("outer", "swap"):
            keys = [k for k in order if k[0] == kind]
            if not keys:
                continue
            nt, nr = groups[keys[0]][0][0][0].shape[-1], groups[keys[0]][1].shape[-1]
            L = np.empty((nc, len(keys) * nq, na, nt))
            R = np.empty((nc, len(keys) * nq, nb, nr))
            for i, k in enumerate(keys):
                tests, Tp = groups[k]
                Lv = L[:, i * nq:(i + 1) * nq]
                np.multiply(tests[0][0], tests[0][1][..., None, None], out=Lv)
                for T, ws in tests[1:]:
                    Lv += T * ws[..., None, None]
                R[:, i * nq:(i + 1) * nq] = Tp
            M = np.matmul(L.reshape(nc, -1, na * nt).transpose(0, 2, 1), R.reshape(nc, -1, nb * nr))
            if kind == "outer":
                K += M.reshape(nc, na, nk, nb, nl)
            else:
                K += M.reshape(nc, na, nl, nb, nk).transpose(0, 1, 4, 3, 2)
        for F, scale in items:
            if F.rest is not None:
                rest = F.rest * (scale * w).reshape(w.shape + (1,) * (F.rest.ndim - 2))
                K += self._block(rule, F.block, rest, a, b, nk, nl)

    def _kron(self, rule, a, b, A, B, sc, ws, scale, K):
        """K_bkcl += Σ_q ws A_kl (∇φ_b · B ∇φ_c) (see _factored)."""
        nc, nq = ws.shape
        na, nb = rule.phi[a].shape[1], rule.phi[b].shape[1]
        nk, nl = K.shape[2], K.shape[4]
        constant = sc is None and np.ndim(A) == 2 and np.ndim(B) == 2
        if np.ndim(A) == 2:                 # A the same at every point: Σ_q ws ∇φ·B∇φ once
            key = ("kron", a, b, np.asarray(B, float).tobytes())
            S = rule.kron_cache.get(key) if constant else None
            if S is None:
                T = np.matmul(rule.dphi[b], np.swapaxes(B, -1, -2))            # (c, q, nb, d)
                Tw = T * (rule.wdet if constant else ws)[..., None, None]
                _, dbq = rule.grad_layouts(a)                                   # (c, na, q·d)
                S = np.matmul(dbq, Tw.transpose(0, 1, 3, 2).reshape(nc, -1, nb))  # (c, na, nb)
                if constant:
                    rule.kron_cache[key] = S
            f = scale if constant else 1.0
            A = np.asarray(A, float)
            for k, l in zip(*np.nonzero(A)):
                K[:, :, k, :, l] += (f * A[k, l]) * S
            return
        T = np.matmul(rule.dphi[b], np.swapaxes(B, -1, -2))                    # (c, q, nb, d)
        Sq = np.matmul(rule.dphi[a], np.swapaxes(T, -1, -2))                    # (c, q, na, nb)
        Aw = (np.broadcast_to(A, (nc, nq, nk, nl)) * ws[..., None, None]).reshape(nc, nq, nk * nl)
        M = np.matmul(Sq.reshape(nc, nq, na * nb).transpose(0, 2, 1), Aw)       # (c, na·nb, nk·nl)
        K += M.reshape(nc, na, nb, nk, nl).transpose(0, 1, 3, 2, 4)

    def _residual_line(self, t, U, Udot) -> np.ndarray:
        """residual() on a 1D mesh: the terms' f0/f1 summed per field, one GEMM per field and
        rule, one bincount (core/line_kernels.py)."""
        lk = self.line
        # the first rule's group of terms writes every entry (residual_values, first=True)
        R = lk.residual_buffer() if self.groups else np.zeros(lk.rdofs.size)
        self.trial_internal = trial = {}
        check = not self._line_residual_checked
        for i, (rule, terms) in enumerate(self.groups):
            vals, grads, rates = lk.fields_into(rule, U, Udot)      # valid during this call
            s = QuadState(t=t, X=rule.Xq, values=vals, grads=grads, rates=rates, dt=self.dt,
                          internal=self.internal, weights=rule.wdet)
            f0: dict = {}
            f1: dict = {}
            for term in terms:
                c = term.evaluate(s, False)
                if check:
                    self._check(term, c, False)
                for k, v in c.f0.items():
                    f0.setdefault(k, []).append(v)
                for k, v in c.f1.items():
                    f1.setdefault(k, []).append(v)
                if c.internal:
                    trial.update(c.internal)
            lk.residual_values(rule, f0, f1, R, first=i == 0)
        self._line_residual_checked = True      # every term's first residual passed check_declared
        out = lk.scatter(R, self.layout.nlocal)
        for frule, terms in self.facet_groups:
            s = frule.state(self.layout, t, U, Udot, self.dt, self.internal)
            frule.residual(self.layout, self.contributions(s, terms, jacobian=False), out)
        return out

    def _jacobian_line(self, t, U, Udot, shift, rates=None) -> np.ndarray:
        """jacobian_values() on a 1D mesh: every block of every term in one GEMM per pair of
        elements and rule (core/line_kernels.py); the values in the line kernels' COO order."""
        lk = self.line
        vals = np.zeros(lk.nvals)
        written: set = set()
        written_rates: set = set()
        for rule, terms in self.groups:
            s = self.state(t, U, Udot, rule)
            blocks: dict = {}
            rate_blocks: dict = {}
            for term in terms:
                c = term.evaluate(s, True)
                self._check(term, c, True)
                stores = [(c.g, None, blocks), (c.gt, shift, blocks)]
                if rates is not None:
                    stores.append((c.gt, None, rate_blocks))        # ∂F/∂U̇ alone, unscaled
                for store, scale, into in stores:
                    for pair, bl in store.items():
                        d = into.setdefault(pair, {})
                        for blk, arr in bl.items():
                            d.setdefault(blk, []).append(arr if scale is None else scale * arr)
            if not blocks.keys() <= self._pairset:    # a term changed its blocks after its first call
                for term in terms:
                    check_declared(term, term.evaluate(s, True))
            lk.jacobian_values(rule, blocks, vals, written)
            if rate_blocks:
                lk.jacobian_values(rule, rate_blocks, rates, written_rates)
        if self.facet_groups:
            self._facet_jacobians(t, U, Udot, shift, lk.pair_views(vals),
                                  lk.pair_views(rates) if rates is not None else None)
        return vals

    def _facet_jacobians(self, t, U, Udot, shift, Ks: dict, Kr: dict | None) -> None:
        """Add the facet terms' element matrices to Ks (and their ∂F/∂U̇ alone to Kr)."""
        for frule, terms in self.facet_groups:
            s = frule.state(self.layout, t, U, Udot, self.dt, self.internal)
            c = self.contributions(s, terms, jacobian=True)
            frule.add_jacobian(self.layout, c, shift, Ks)
            if Kr is not None and c.gt:
                frule.add_jacobian(self.layout, Contribution(gt=c.gt), 1.0, Kr)

    def pair_views(self, vals: np.ndarray) -> dict:
        """Each coupled pair's element matrices (nc, na, nk, nb, nl) as views into the COO
        values `vals` (the one array that goes to setValuesCOO)."""
        if self.line is not None:
            return self.line.pair_views(vals)
        lay = self.layout
        Ks, off = {}, 0
        for a, b in self.pairs:
            shp = (self.nc, self.phi[a].shape[1], lay.fields[lay.index[a]].ncomp, self.phi[b].shape[1],
                   lay.fields[lay.index[b]].ncomp)
            n = int(np.prod(shp))
            Ks[(a, b)] = vals[off:off + n].reshape(shp)
            off += n
        return Ks

    def jacobian_values(self, t: float, U: np.ndarray, Udot: np.ndarray | None, shift: float,
                        rates: np.ndarray | None = None) -> np.ndarray:
        """The Jacobian ∂F/∂U + shift ∂F/∂U̇ as COO values; `rates` (an array of the same
        size), if given, receives ∂F/∂U̇ alone, so that the Jacobian at another shift is
        vals + (shift' − shift)·rates without evaluating the terms again."""
        if rates is not None:
            rates.fill(0.0)
        if self.line is not None:
            return self._jacobian_line(t, U, Udot, shift, rates)
        vals = np.zeros(len(self.coo_rows))
        Ks = self.pair_views(vals)
        Kr = self.pair_views(rates) if rates is not None else None
        for full, terms in self.groups:
            for cells in self._cell_chunks():
                rule = full.chunk(cells)
                s = self.state(t, U, Udot, rule, cells)
                c = self.contributions(s, terms, jacobian=True)
                if not (c.g.keys() <= self._pairset and c.gt.keys() <= self._pairset):
                    for term in terms:                # a term changed its blocks after its first call
                        check_declared(term, term.evaluate(s, True))
                self._factor_memo = {}        # ∇φ·f of the factored blocks, shared by the pairs
                for (a, b), Kall in Ks.items():
                    K = Kall[cells]
                    items = [(blk, arr, 1.0) for blk, arr in c.g.get((a, b), {}).items()]
                    items += [(blk, arr, shift) for blk, arr in c.gt.get((a, b), {}).items()]
                    self._add_blocks(rule, items, a, b, K)
                    if Kr is not None and (a, b) in c.gt:           # ∂F/∂U̇ alone, unscaled
                        self._add_blocks(rule, [(blk, arr, 1.0) for blk, arr in c.gt[(a, b)].items()],
                                         a, b, Kr[(a, b)][cells])
        self._factor_memo = {}
        self._facet_jacobians(t, U, Udot, shift, Ks, Kr)
        return vals

    def _add_blocks(self, rule: _Rule, items, a: str, b: str, K: np.ndarray) -> None:
        """Add the element matrices of a pair's blocks [(block, array, scale)] to K
        (c, nb_a, nk, nb_b, nl): the factored ones together, the plain ones one by one."""
        w = rule.wdet
        nk, nl = K.shape[2], K.shape[4]
        factored = [(arr, scale) for _, arr, scale in items if isinstance(arr, Factored)]
        if factored:
            self._factored(rule, factored, a, b, K)
        for blk, arr, scale in items:
            if isinstance(arr, Factored):
                continue
            if scale != 1.0:
                arr = scale * arr
            K += self._block(rule, blk, arr * w.reshape(w.shape + (1,) * (arr.ndim - 2)), a, b, nk, nl)

    def rule_of(self, term: Term) -> _Rule:
        """The quadrature rule a term is evaluated on (its internal variables live there)."""
        for rule, terms in self.groups:
            if any(t is term for t in terms):
                return rule
        raise KeyError(f"{type(term).__name__} is not a cell term of this assembler")

    def state_for(self, term: Term, t: float, U: np.ndarray, Udot: np.ndarray | None,
                  main_state: QuadState | None = None) -> QuadState:
        """The quadrature state on the rule a term is evaluated on; main_state, U's state on the
        main rule if the caller has it, is reused when the term is integrated there."""
        rule = self.rule_of(term)
        return main_state if main_state is not None and rule is self.main else self.state(t, U, Udot, rule)

    def quadrature_points(self, term: Term) -> tuple[np.ndarray, np.ndarray]:
        """(X (nc, nq, dim), weights (nc, nq)) of the rule a term is evaluated on: where its
        internal variables live, and the weights × |det J| that integrate over the cells."""
        rule = self.rule_of(term)
        return rule.Xq, rule.wdet

    # -- internal variables --------------------------------------------------------------
    def commit(self) -> None:
        """Accept the internal variables of the last residual evaluation (after a step)."""
        for k, v in self.trial_internal.items():
            self.internal[k] = v.copy()

    def set_time_step(self, dt: float) -> None:
        """The step the next evaluations belong to (rate-dependent laws read it as `s.dt`)."""
        self.dt = float(dt)

    def internal_variables(self) -> dict[str, np.ndarray]:
        """The committed internal variables at quadrature points (name → (nc, nq, ...)), a copy."""
        return {k: v.copy() for k, v in self.internal.items()}

    def set_internal_variables(self, values: dict[str, np.ndarray]) -> None:
        """Replace committed internal variables (a restart); every name must be one of this
        assembler's, with its shape."""
        for k, v in values.items():
            if k not in self.internal or np.shape(v) != self.internal[k].shape:
                raise ValueError(f"internal variable {k!r} of shape {np.shape(v)} does not fit this scene")
            self.internal[k] = np.array(v, dtype=float, copy=True)
