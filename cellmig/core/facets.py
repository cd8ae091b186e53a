"""Terms integrated over a named boundary region (e.g. a traction on the slab's basal face).

A term with `region = "name"` is evaluated at quadrature points of the region's faces; the
fields, their gradients (from the cell behind each face) and rates are available as for
cell terms, plus the reference outward normal. Only f0 and the g0/g1 blocks (test values)
are meaningful on a face. The element vectors and matrices land on the dofs of the cell
behind each face, inside the Jacobian's cell pattern.
"""
from __future__ import annotations

import numpy as np

from .elements import quadrature
from .terms import QuadState, expand_compact


class FacetRule:
    def __init__(self, layout, region: str, degree: int, Jinv):
        mesh = layout.mesh
        dm, dim = mesh.dm, mesh.dim
        pts = mesh.region_points(region)
        fS, fE = dm.getHeightStratum(1)
        faces = pts[(pts >= fS) & (pts < fE)]
        cell_of = {int(c): i for i, c in enumerate(range(mesh.cStart, mesh.cEnd))}
        cells, local = [], []
        for f in faces:
            sup = [int(c) for c in dm.getSupport(int(f)) if mesh.cStart <= c < mesh.cEnd]
            if len(sup) != 1:
                continue          # an interior face in the label: not a boundary
            c = cell_of[sup[0]]
            clo = dm.getTransitiveClosure(int(f))[0]
            fv = set(int(v) for v in clo if mesh.vStart <= v < mesh.vEnd)
            opp = [k for k, v in enumerate(mesh.cell_vertices[c]) if int(v) not in fv]
            cells.append(c)
            local.append(opp[0])
        self.cells = np.array(cells, dtype=np.int64)
        self.local = np.array(local, dtype=np.int64)
        nf = len(self.cells)
        verts_ref = np.vstack([np.zeros((1, dim)), np.eye(dim)])
        if dim > 1:
            qf = quadrature(dim - 1, degree)
            fpts, fw = qf.points, qf.weights
        else:
            fpts, fw = np.zeros((1, 0)), np.ones(1)
        bary = np.hstack([1 - fpts.sum(axis=1, keepdims=True), fpts])          # (nqf, dim)
        Xv = mesh.cell_vertex_coords()[self.cells] if nf else np.zeros((0, dim + 1, dim))
        self.tables = {}
        nq = len(fw)
        self.Xq = np.zeros((nf, nq, dim))
        self.wdet = np.zeros((nf, nq))
        self.normal = np.zeros((nf, nq, dim))
        self.xi = np.zeros((nf, nq, dim))
        for k in range(dim + 1):
            sel = np.flatnonzero(self.local == k)
            fverts = [j for j in range(dim + 1) if j != k]
            xi = bary @ verts_ref[fverts]                                        # (nqf, dim) in the cell
            self.xi[sel] = xi
            if not len(sel):
                continue
            P = Xv[sel][:, fverts]                                              # (n, dim, dim) face vertices
            self.Xq[sel] = np.einsum("qj,njd->nqd", bary, P)
            if dim == 1:
                meas = np.ones(len(sel))
                n = np.sign(P[:, 0, :] - Xv[sel][:, k, :])
            elif dim == 2:
                t = P[:, 1] - P[:, 0]
                meas = np.linalg.norm(t, axis=1)
                n = np.stack([t[:, 1], -t[:, 0]], axis=1) / meas[:, None]
            else:
                cr = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
                meas = 0.5 * np.linalg.norm(cr, axis=1)
                n = cr / (2 * meas[:, None])
            away = np.einsum("nd,nd->n", n, P.mean(axis=1) - Xv[sel][:, k, :])
            n[away < 0] *= -1
            ref_meas = 0.5 if dim == 3 else 1.0           # the facet rule's weights sum to this
            self.wdet[sel] = (meas / ref_meas)[:, None] * fw[None, :]
            self.normal[sel] = n[:, None, :]
        self.phi, self.dphi = {}, {}
        for f in layout.fields:
            el = layout.elements[f.name]
            nb = el.nbasis
            phi = np.zeros((nf, nq, nb))
            dphi = np.zeros((nf, nq, nb, dim))
            for k in range(dim + 1):
                sel = np.flatnonzero(self.local == k)
                if not len(sel):
                    continue
                v, dref = el.tabulate(self.xi[sel][0])
                phi[sel] = v
                dphi[sel] = np.einsum("qbr,nri->nqbi", dref, Jinv[self.cells[sel]])
            self.phi[f.name], self.dphi[f.name] = phi, dphi

    def state(self, layout, t, U, Udot, dt, internal):
        vals, grads, rates = {}, {}, {}
        for f in layout.fields:
            dofs = layout.cell_dofs[f.name][self.cells]
            nb = dofs.shape[1] // f.ncomp
            Ue = U[dofs].reshape(len(self.cells), nb, f.ncomp)
            vals[f.name] = np.einsum("nqb,nbk->nqk", self.phi[f.name], Ue)
            grads[f.name] = np.einsum("nqbd,nbk->nqkd", self.dphi[f.name], Ue)
            rates[f.name] = (np.einsum("nqb,nbk->nqk", self.phi[f.name], Udot[dofs].reshape(len(self.cells), nb, f.ncomp))
                             if Udot is not None else np.zeros_like(vals[f.name]))
        s = QuadState(t=t, X=self.Xq, values=vals, grads=grads, rates=rates, dt=dt, internal=internal)
        s.normal = self.normal
        return s

    def residual(self, layout, c, out):
        for f in layout.fields:
            if f.name not in c.f0:
                continue
            R = np.einsum("nqk,nqb->nbk", c.f0[f.name] * self.wdet[..., None], self.phi[f.name])
            out += np.bincount(layout.cell_dofs[f.name][self.cells].ravel(), weights=R.ravel(), minlength=len(out))

    def add_jacobian(self, layout, c, shift, Ks):
        for (a, b), K in Ks.items():
            nk = K.shape[2]
            blocks = [(blk, arr) for blk, arr in c.g.get((a, b), {}).items()]
            blocks += [(blk, shift * arr) for blk, arr in c.gt.get((a, b), {}).items()]
            for blk, arr in blocks:
                arr = expand_compact(blk, arr, nk)
                w = arr * self.wdet.reshape(self.wdet.shape + (1,) * (arr.ndim - 2))
                if blk == "g0":
                    Kf = np.einsum("nqkl,nqb,nqB->nbkBl", w, self.phi[a], self.phi[b])
                elif blk == "g1":
                    Kf = np.einsum("nqkle,nqb,nqBe->nbkBl", w, self.phi[a], self.dphi[b])
                else:
                    raise ValueError(f"a face term cannot have a {blk} block (test gradients)")
                np.add.at(K, self.cells, Kf)
