"""Evaluate fields (values and gradients) at arbitrary reference points, in parallel.

Each rank locates the points in its own cells (in 1D by sorting; in 2D/3D the k nearest
cell centroids, then every cell whose box holds a point they missed, each with a
barycentric test; with a `shift`, of the shifted points first), evaluates there, and the
results meet on rank 0 (the lowest rank that holds the point, or its shifted point first,
wins, so every point is reported once).
"""
from __future__ import annotations

import weakref

import numpy as np

from .fields import FieldLayout


def _interval_candidates(Xv: np.ndarray, P: np.ndarray, tol: float, side: str = "left") -> np.ndarray:
    """1D cells holding the points, found by sorting instead of a k-d tree (importing
    scipy.spatial takes longer than a companion run of the error estimate).
    Columns: the cells to try in order. A point on a vertex lies in two cells: the one on
    `side` of it comes first ("left": the cell ending there). (A k-d tree takes
    the nearer centre and breaks ties in its own order: either side about as often.)"""
    lo, hi = Xv[:, :, 0].min(axis=1), Xv[:, :, 0].max(axis=1)
    order = np.argsort(lo)
    left = lo[order]
    x = P[:, 0]
    i = np.clip(np.searchsorted(left, x, side="right") - 1, 0, len(order) - 1)
    c = order[i]                       # the cell starting at or before x
    size = hi[c] - lo[c]
    prev = order[np.maximum(i - 1, 0)]
    nxt = order[np.minimum(i + 1, len(order) - 1)]
    on_lo = (np.abs(x - lo[c]) <= tol * size) & (i > 0)                  # c starts there, prev ends there
    on_hi = (np.abs(x - hi[c]) <= tol * size) & (i < len(order) - 1)     # (x rounded below c's end)
    left_cell = np.where(on_lo, prev, c)
    right_cell = np.where(on_lo, c, np.where(on_hi, nxt, c))
    first, second = (left_cell, right_cell) if side == "left" else (right_cell, left_cell)
    return np.column_stack([first, second])


def _on_side(Xv: np.ndarray, cell: np.ndarray, P: np.ndarray, side: str, tol: float) -> np.ndarray:
    """Whether each point's cell lies on `side` of it or holds it inside (1D)."""
    lo, hi = Xv[cell, :, 0].min(axis=1), Xv[cell, :, 0].max(axis=1)
    x, size = P[:, 0], hi - lo
    if side == "left":
        return ~(np.abs(x - lo) <= tol * size)        # not a cell starting at the point
    return ~(np.abs(x - hi) <= tol * size)            # not a cell ending at the point


def _box_candidates(Xv: np.ndarray, T: np.ndarray, rows: np.ndarray, tol: float) -> np.ndarray | None:
    # (a brute-force pass over the cells per row: `rows` are only points near this rank's
    # cells, see Probe, so the pass stays short)
    """Candidates (n, w) where the rows `rows` get every cell whose bounding box holds their
    point (padded with the first; the other rows: cell 0, whose test fails or is harmless as
    they are found already), or None if no box holds any."""
    lo, hi = Xv.min(axis=1), Xv.max(axis=1)
    pad = tol * (hi - lo).max(axis=1, keepdims=True)
    extra = [np.flatnonzero(((lo - pad <= T[i]) & (T[i] <= hi + pad)).all(axis=1)) for i in rows]
    width = max((len(e) for e in extra), default=0)
    if width == 0:
        return None
    out = np.zeros((len(T), width), dtype=np.intp)
    for i, e in zip(rows, extra):
        if len(e):
            out[i, :len(e)] = e
            out[i, len(e):] = e[0]
    return out


def octant_shifts(points: np.ndarray, box) -> list[np.ndarray | None]:
    # `box`: () -> (lo, hi), called in 2D/3D only
    """For `Probe(shift=…)`: per point, small shifts towards every octant (±1 per axis,
    times 1, √2, √3 over √3: rationally independent, so that no shift lies in a face of a
    structured mesh; 1e-7 of the box's size: far below a cell, far above the containment
    tolerance), turned back into the box (lo, hi) = box() where they would leave it (a point on its
    side: the cells inside). In 1D [None]: the probe's `side` does that there."""
    import itertools
    P = np.asarray(points, float)
    d = P.shape[1]
    if d == 1:
        return [None]
    lo, hi = (np.asarray(b, float)[:d] for b in box())
    base = np.array([1.0, np.sqrt(2.0), np.sqrt(3.0)])[:d] / np.sqrt(3.0) * 1e-7 * float(np.max(hi - lo))
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=d):
        S = np.broadcast_to(base * np.array(signs), P.shape).copy()
        S[(P + S < lo) | (P + S > hi)] *= -1.0
        out.append(S)
    return out


_GEOMETRY: dict = {}          # id(mesh) -> (a weak reference to it, its geometry); Mesh is not hashable


def _geometry(m) -> dict:
    """What locating points needs of a mesh's local cells, made once per mesh (the reference
    mesh does not move): a profile's 2^d octant probes, its 1D side probes and every later
    profile share it. Xv, the inverse Jacobians; in 2D/3D the cell centres' k-d tree and its
    reach (no cell of this rank holds a point farther than that from every centre)."""
    ref, g = _GEOMETRY.get(id(m), (None, None))
    if ref is None or ref() is not m:
        Xv = m.cell_vertex_coords()
        g = {"Xv": Xv}
        if len(Xv):
            g["Jinv"] = np.linalg.inv(np.transpose(Xv[:, 1:] - Xv[:, :1], (0, 2, 1)))
            if m.dim > 1:
                from scipy.spatial import cKDTree   # slow to import: only where needed
                centres = Xv.mean(axis=1)
                g["tree"] = cKDTree(centres)
                g["reach"] = float(np.sqrt(((Xv - centres[:, None]) ** 2).sum(axis=-1)).max()) * (1 + 1e-6)
        _GEOMETRY[id(m)] = (weakref.ref(m, lambda _, key=id(m): _GEOMETRY.pop(key, None)), g)
    return g


class Probe:
    """`side` (1D meshes): at a point on a vertex, the cell on that side of it ("left": the
    cell ending there; at the mesh's ends the only cell), on any number of ranks.
    `two_sided` (the same on every rank): whether some point lies on a vertex between two
    cells, where a probe of the other side would see the other cell (only in 1D).
    `shift` (2D/3D meshes): the cell is the one holding point + shift, the values are those
    of that cell at the point itself: a point on a face or an edge then has one cell, the
    one on the side of `shift`, whatever the partition (without it, the first cell found
    on the lowest rank holding the point: a discontinuous field such as σ_xx of P1 then
    depended on the number of ranks, by far more than round-off on the membrane's midline)."""
    def __init__(self, layout: FieldLayout, points: np.ndarray, tol: float = 1e-9, side: str = "left",
                 shift: np.ndarray | None = None):
        self.layout = layout
        m = layout.mesh
        self.comm = m.comm
        P = np.asarray(points, float).reshape(-1, m.dim)
        self.points = P
        T = P if shift is None or m.dim == 1 else P + np.asarray(shift, float).reshape(-1, m.dim)   # the test points
        geo = _geometry(m)
        Xv = geo["Xv"]
        self.cell = np.full(len(P), -1)
        self.xi = np.zeros_like(P)
        two_sided = False
        fallback = np.zeros(len(P), bool)      # found only without the shift (a curved boundary)
        if len(Xv):
            Jinv = geo["Jinv"]
            # tiers of (test points, candidate cells per point, a fallback?), tried in order
            if m.dim == 1:
                cand = _interval_candidates(Xv, P, tol, side)
                two_sided = bool((cand[:, 0] != cand[:, 1]).any())
                tiers = [(P, cand, False)]
            else:
                k = min(16 if m.dim == 2 else 64, len(Xv))     # a tet mesh: many cells around an edge
                tree, reach = geo["tree"], geo["reach"]

                def nearest(Q):
                    dist, idx = tree.query(Q, k=k)
                    dist = np.asarray(dist).reshape(len(P), k)
                    return np.asarray(idx).reshape(len(P), k), dist[:, 0] <= reach
                cand, near = nearest(T)
                tiers = [(T, cand, False), (T, near, False)]
                if T is not P:
                    # a shifted point no rank holds (a boundary the shifts, turned back into
                    # the domain's box, still leave: a hole, a curved side): the point's own
                    # cells, after every rank's shifted ones (see the score below)
                    cand, near = nearest(P)
                    tiers += [(P, cand, True), (P, near, True)]
            for Tt, cand, is_fallback in tiers:
                todo = self.cell < 0
                if not todo.any():
                    break
                if cand.dtype == bool:
                    # the nearest centroids can miss the cell that holds a point on a stretched
                    # mesh (the slab's cells are 12.5 × 2.5 × 1.5 μm: the neighbours across the
                    # thin axes are nearer): every cell whose box holds one of the points left
                    # that lie within reach of this rank's cells (not the other ranks' points)
                    cand = _box_candidates(Xv, Tt, np.flatnonzero(todo & cand), tol)
                    if cand is None:
                        continue
                for j in range(cand.shape[1]):
                    todo = self.cell < 0
                    if not todo.any():
                        break
                    c = cand[:, j]
                    xt = np.einsum("nij,nj->ni", Jinv[c], Tt - Xv[c, 0])
                    bary = np.hstack([1 - xt.sum(axis=1, keepdims=True), xt])
                    inside = todo & (bary >= -tol).all(axis=1)
                    xi = xt if Tt is P else np.einsum("nij,nj->ni", Jinv[c], P - Xv[c, 0])
                    if is_fallback:
                        fallback |= inside
                    self.cell[inside] = c[inside]
                    self.xi[inside] = xi[inside]
            self.Jinv = Jinv
        found = self.cell >= 0
        # the lowest rank holding a point (its shifted point, where shifted) reports it; in 1D
        # first among the ranks whose cell is on `side` of it (a vertex between two ranks' cells)
        rank, size = self.comm.Get_rank(), self.comm.Get_size()
        score = np.where(found, rank, 2 * size)
        if m.dim == 1 and found.any():
            wrong = ~_on_side(Xv, self.cell[found], P[found], side, tol)
            score[np.flatnonzero(found)[wrong]] += size
        # a rank holding the point but not its shifted test point reports it only where no
        # rank holds the test point (a curved boundary)
        score[fallback] += size
        from mpi4py import MPI
        # the flag rides along as one more entry (0 where some rank has a two-sided point)
        score = np.append(score, 0 if two_sided else 1)
        best = np.empty_like(score)
        self.comm.Allreduce(score, best, op=MPI.MIN)   # elementwise
        self.two_sided = bool(best[-1] == 0)
        score, best = score[:-1], best[:-1]
        self.mine = found & (best == score)
        self.missing = best == 2 * size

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
            # every point at its own reference coordinates: row j of the tables is point j's
            phi, dref = el.tabulate(self.xi[idx])
            vals = np.einsum("jb,jbc->jc", phi, Ue)
            grads = np.einsum("jbc,jbe->jce", Ue, np.einsum("jbd,jde->jbe", dref, self.Jinv[c]))
        parts = self.comm.gather((idx, vals, grads), root=0)
        if self.comm.Get_rank() != 0:
            return None, None
        V = np.full((len(self.points), f.ncomp), np.nan)
        G = np.full((len(self.points), f.ncomp, d), np.nan)
        for i, v, g in parts:
            V[i], G[i] = v, g
        return V, G
