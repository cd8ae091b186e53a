"""What the figures of a run need beyond history.csv and profile.csv: `final_cells.npz`.

Written by rank 0 at the end of a run (collective: every rank hands over its cells):

    X        (nc, nv, d)  reference vertex coordinates of every cell
    x        (nc, nv, d)  current vertex coordinates (X + u)
    sigma    (nc, 3, 3)   Cauchy stress per cell (kPa), averaged over the cell's quadrature
                          points of the momentum rule: P1's exact cell value
    p        (nc, nv, d)  polarisation at the cells' vertices
    outline_t   (k,)      2D: times (s) of the outlines
    outline_x   (k, ne, 2, 2)  the boundary edges' current end points at those times

The outlines are taken at the start of the run and at equal fractions of its span
(`OUTLINES` of them), during the run. Meshes above `MAX_CELLS` cells are left out (the
gather to one rank would cost more than the figure is worth).
"""
from __future__ import annotations

import os

import numpy as np

MAX_CELLS = 200_000
OUTLINES = 6


def _vertex_values(sim, U, field):
    lay = sim.layout
    nc, nv = sim.mesh.ncells, sim.mesh.dim + 1
    f = lay.fields[lay.index[field]]
    dofs = lay.cell_dofs[field].reshape(nc, -1, f.ncomp)
    return U[dofs[:, :nv]]


def _gather(comm, a):
    parts = comm.gather(np.ascontiguousarray(a), root=0)
    return np.concatenate(parts) if parts is not None else None


def _current_vertices(sim, U):
    return sim.mesh.cell_vertex_coords() + _vertex_values(sim, U, "u")


def wanted(sim) -> bool:
    return bool(sim.mechanics) and sim.mesh.global_num_cells() <= MAX_CELLS


class Outlines:
    """The monolayer's outline (2D) at OUTLINES + 1 times of a run; `take(sim)` after every
    step (collective; it gathers only at the times it keeps)."""

    def __init__(self, sim, t_end: float):
        self.active = sim.mesh.dim == len(sim.parts.reduction.summary_axes) > 1 and wanted(sim)   # a plane mesh (membrane)
        self.t, self.x = [], []
        if not self.active:
            return
        t0 = float(sim.t)
        self.times = [t0 + (t_end - t0) * k / OUTLINES for k in range(1, OUTLINES + 1)]
        self.edges = None
        X = _gather(sim.comm, sim.mesh.cell_vertex_coords())
        if X is not None:
            self.edges = boundary_edges(X)
        self._keep(sim, t0)

    def _keep(self, sim, t):
        xv = _gather(sim.comm, _current_vertices(sim, sim.local_solution()))
        if xv is not None:
            flat = xv.reshape(-1, 2)
            self.t.append(t)
            self.x.append(flat[self.edges])

    def take(self, sim):
        if not self.active or not self.times:
            return
        t = float(sim.t)
        if t >= self.times[0] - 1e-9 * max(1.0, abs(t)):
            while self.times and t >= self.times[0] - 1e-9 * max(1.0, abs(t)):
                self.times.pop(0)
            self._keep(sim, t)


def boundary_edges(X: np.ndarray) -> np.ndarray:
    """(ne, 2) indices into X.reshape(-1, 2) of the triangle edges that belong to one cell only."""
    nc = len(X)
    local = np.array([[0, 1], [1, 2], [2, 0]])
    idx = (np.arange(nc)[:, None, None] * 3 + local[None]).reshape(-1, 2)       # (3nc, 2) vertex slots
    pts = X.reshape(-1, 2)
    # vertices are the same bits in every cell that holds them: key each by its coordinates
    _, vid = np.unique(pts, axis=0, return_inverse=True)
    vid = vid.ravel()
    key = np.sort(vid[idx], axis=1)
    _, first, count = np.unique(key, axis=0, return_index=True, return_counts=True)
    return idx[first[count == 1]]


def write(sim, folder: str, outlines: Outlines | None = None) -> str | None:
    """final_cells.npz in `folder` (collective; rank 0 writes). None when left out."""
    if not wanted(sim):
        return None
    from cellmig.model import mechanics
    U = sim.local_solution()
    sig = mechanics.cell_arrays(sim, U)["sigma [kPa]"].reshape(-1, 3, 3)
    comm = sim.comm
    out = {"X": _gather(comm, sim.mesh.cell_vertex_coords()), "x": _gather(comm, _current_vertices(sim, U)),
           "sigma": _gather(comm, sig), "p": _gather(comm, _vertex_values(sim, U, "p")),
           "t": np.array(float(sim.t))}
    if comm.Get_rank() != 0:
        return None
    if outlines is not None and outlines.active and outlines.t:
        out["outline_t"] = np.array(outlines.t)
        out["outline_x"] = np.array(outlines.x)
    path = os.path.join(folder, "final_cells.npz")
    tmp = path + ".tmp.npz"
    np.savez(tmp, **out)
    os.replace(tmp, path)
    return path
