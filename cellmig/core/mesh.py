"""Meshes: PETSc DMPlex from structured generators or gmsh, distributed over the ranks.

Every mesh is made the same way: rank 0 holds a cell list and vertex coordinates (from a
structured generator here, or from gmsh), `DMPlex.createFromCellList` interpolates it, one
DMLabel per named boundary or cell region marks its entities (value 1), and PETSc
distributes it with a real partitioner (PT-Scotch where the PETSc build has it, its random
generator reset first, so that a mesh's partition does not depend on what the process
partitioned before). After the
distribution every region label is completed with closures, so a boundary condition on a
P2 field finds the edges as well as the vertices of its faces.

We build simplices ourselves rather than with DMPlex's box generator: this PETSc has no
triangle/tetgen, and owning the cell list gives the same labelled meshes on every build.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from petsc4py import PETSc

from .elements import REF_EDGES

FacetPredicate = Callable[[np.ndarray], np.ndarray]  # centroids (n, dim) -> bool (n,)


def _partition(dm: PETSc.DMPlex, partitioner: str | None) -> None:
    if dm.getComm().getSize() == 1:
        return
    part = dm.getPartitioner()
    for name in ([partitioner] if partitioner else ["ptscotch", "parmetis", "simple"]):
        try:
            part.setType(name)
            part.setUp()
            if name == "ptscotch":
                _reset_ptscotch_random()
            return
        except PETSc.Error:
            continue
    raise RuntimeError(f"partitioner {partitioner!r} is not available in this PETSc build")


def _reset_ptscotch_random() -> None:
    """PT-Scotch runs on one thread and from a reset random generator, so that the same mesh
    gets the same partition whatever the process partitioned before.

    Threads: Debian's Scotch 7 is built with threads and without SCOTCH_DETERMINISTIC, and by
    default starts one thread per core; the threads' race makes a few partitions in a
    hundred of the same mesh differ on 2 ranks (docs/solvers.md, "Numbers behind the code").
    Scotch reads SCOTCH_PTHREAD_NUMBER at each call, so it is set here, over any value from
    outside: the ranks already hold the cores, and the graph partitioned is the whole mesh on rank 0. (It
    stays set for the process and its children, so other Scotch users in it — MUMPS's
    orderings where a build has them — run on one thread too. Partitions differ from those
    of a threaded Scotch.)

    Random generator: PT-Scotch draws from one random generator per process, so the partition of a mesh
    depended on what the process had partitioned before: a run and its restart in one process
    (or two runs of the same config) could get different partitions on 3 ranks, sums in another
    order, and an adaptive step controller turned that round-off into differences a
    restart must not have (tests/test_restart_exact.py). Resetting the generator before each partition (a
    local call on every rank) gives the same mesh the same partition whatever ran before."""
    os.environ["SCOTCH_PTHREAD_NUMBER"] = "1"
    reset = _ptscotch_random_reset()
    if reset is not None:
        reset()


@functools.lru_cache(maxsize=1)
def _ptscotch_random_reset():
    """PT-Scotch's SCOTCH_randomReset from the loaded libpetsc, or None where this PETSc build
    does not export it (its partitions may then depend on the process's history)."""
    import ctypes

    import petsc4py
    try:
        cfg = petsc4py.get_config()
        libdir = os.path.join(cfg["PETSC_DIR"], cfg.get("PETSC_ARCH") or "", "lib")
        names = sorted((n for n in os.listdir(libdir) if n.startswith("libpetsc.so")), key=len, reverse=True)
    except (OSError, KeyError):
        return None
    # the versioned file first (libpetsc.so itself may be a linker script): the one loaded
    for name in names:
        try:
            fn = ctypes.CDLL(os.path.join(libdir, name)).SCOTCH_randomReset
        except (OSError, AttributeError):
            continue
        fn.restype = None
        return fn
    return None


@dataclass
class Mesh:
    """A distributed simplex mesh with named regions and the cell tables assembly needs."""

    dm: PETSc.DMPlex
    dim: int
    boundary_regions: list[str]
    cell_regions: list[str] = field(default_factory=list)

    def __post_init__(self):
        dm = self.dm
        self.comm = dm.getComm().tompi4py()
        self.cStart, self.cEnd = dm.getHeightStratum(0)
        self.vStart, self.vEnd = dm.getDepthStratum(0)
        self.eStart, self.eEnd = dm.getDepthStratum(1)
        nv = self.dim + 1
        ne = len(REF_EDGES[self.dim])
        ncell = self.cEnd - self.cStart
        coords = dm.getCoordinatesLocal().getArray().reshape(-1, self.dim)
        self.vertex_coords = coords.copy()  # row v - vStart
        verts = np.empty((ncell, nv), dtype=np.int64)
        edges = np.empty((ncell, ne), dtype=np.int64)
        for i, c in enumerate(range(self.cStart, self.cEnd)):
            pts = dm.getTransitiveClosure(c)[0]
            verts[i] = pts[(pts >= self.vStart) & (pts < self.vEnd)]
            if self.dim > 1:
                edges[i] = pts[(pts >= self.eStart) & (pts < self.eEnd)]
            else:
                edges[i, 0] = c
        # Orient every cell positively (PETSc's tetrahedra come out negative).
        X = coords[verts - self.vStart]
        J = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
        neg = np.linalg.det(J) < 0 if self.dim > 1 else X[:, 1, 0] < X[:, 0, 0]
        if self.dim > 1:
            verts[neg, 1], verts[neg, 2] = verts[neg, 2].copy(), verts[neg, 1].copy()
        else:
            verts[neg] = verts[neg][:, ::-1]
        self.cell_vertices = verts
        self.cell_edges = self._order_edges(verts, edges) if self.dim > 1 else edges
        self.ncells = ncell

    def _order_edges(self, verts, edges):
        """Reorder each cell's closure edges to REF_EDGES, matching by vertex pairs."""
        dm = self.dm
        ev = np.empty((self.eEnd - self.eStart, 2), dtype=np.int64)
        for e in range(self.eStart, self.eEnd):
            ev[e - self.eStart] = dm.getCone(e)
        ev.sort(axis=1)
        have = ev[edges - self.eStart]                     # (nc, ne, 2) sorted pairs
        ref = np.sort(verts[:, REF_EDGES[self.dim]], axis=2)  # (nc, ne, 2)
        match = (have[:, None, :, :] == ref[:, :, None, :]).all(axis=3)  # (nc, ref, have)
        if not match.any(axis=2).all():
            raise RuntimeError("mesh edges do not match their cells' vertices")
        return np.take_along_axis(edges, match.argmax(axis=2), axis=1)

    # -- geometry --------------------------------------------------------------------
    def cell_vertex_coords(self) -> np.ndarray:
        return self.vertex_coords[self.cell_vertices - self.vStart]

    def region_points(self, name: str) -> np.ndarray:
        """Local points (any depth) of a region label, closures included."""
        label = self.dm.getLabel(name)
        if label is None or label.handle == 0:
            raise KeyError(f"mesh has no region {name!r}; it has {self.boundary_regions + self.cell_regions}")
        if self.dm.getStratumSize(name, 1) == 0:   # an empty stratum's IS is NULL: do not touch it
            return np.empty(0, np.int64)
        return np.asarray(self.dm.getStratumIS(name, 1).getIndices(), dtype=np.int64)

    def global_num_cells(self) -> int:
        return self.comm.allreduce(self.ncells)

    def bounding_box(self):
        lo = self.vertex_coords.min(axis=0) if len(self.vertex_coords) else np.full(self.dim, np.inf)
        hi = self.vertex_coords.max(axis=0) if len(self.vertex_coords) else np.full(self.dim, -np.inf)
        from mpi4py import MPI
        glo, ghi = np.empty(self.dim), np.empty(self.dim)
        self.comm.Allreduce(np.ascontiguousarray(lo, float), glo, op=MPI.MIN)   # buffers: elementwise
        self.comm.Allreduce(np.ascontiguousarray(hi, float), ghi, op=MPI.MAX)
        return glo, ghi

    def max_cell_size(self) -> float:
        """The longest edge of any cell, over all ranks."""
        from mpi4py import MPI
        X = self.cell_vertex_coords()
        e = REF_EDGES[self.dim]
        h = np.linalg.norm(X[:, e[:, 1]] - X[:, e[:, 0]], axis=2).max() if len(X) else 0.0
        return self.comm.allreduce(float(h), op=MPI.MAX)


def from_cell_list(comm, dim: int, cells: np.ndarray | None, coords: np.ndarray | None,
                   facet_regions: dict[str, FacetPredicate | set] | None = None,
                   cell_regions: dict[str, np.ndarray] | None = None,
                   partitioner: str | None = None) -> Mesh:
    """Build and distribute a mesh from a cell list held on rank 0 (others pass None).

    facet_regions: name -> predicate on facet centroids, or a set of sorted vertex tuples.
    cell_regions: name -> indices of cells (rank 0 numbering) in that region.
    """
    comm = comm if isinstance(comm, PETSc.Comm) else PETSc.Comm(comm)
    rank = comm.getRank()
    nvc = dim + 1
    if rank != 0 or cells is None:
        cells = np.zeros((0, nvc), dtype=PETSc.IntType)
        coords = np.zeros((0, dim))
    cells = np.ascontiguousarray(cells, dtype=PETSc.IntType)
    coords = np.ascontiguousarray(coords, dtype=PETSc.RealType).reshape(-1, dim)
    dm = PETSc.DMPlex().createFromCellList(dim, cells, coords, interpolate=True, comm=comm)
    facet_regions = dict(facet_regions or {})
    cell_regions = dict(cell_regions or {})
    names = sorted(facet_regions)
    for name in names + sorted(cell_regions):
        dm.createLabel(name)
    if rank == 0 and len(cells):
        fStart, fEnd = dm.getHeightStratum(1)
        vStart, vEnd = dm.getDepthStratum(0)
        dm.createLabel("_boundary")
        dm.markBoundaryFaces("_boundary", 1)
        bfaces = np.asarray(dm.getStratumIS("_boundary", 1).getIndices(), dtype=np.int64)
        fverts = []
        for f in bfaces:
            pts = dm.getTransitiveClosure(int(f))[0]
            fverts.append(np.sort(pts[(pts >= vStart) & (pts < vEnd)] - vStart))
        fverts = np.array(fverts, dtype=np.int64).reshape(len(bfaces), -1)
        centroids = coords[fverts].mean(axis=1)
        for name, sel in facet_regions.items():
            if callable(sel):
                mask = np.asarray(sel(centroids), dtype=bool)
            else:
                mask = np.array([tuple(v) in sel for v in fverts], dtype=bool)
            for f in bfaces[mask]:
                dm.setLabelValue(name, int(f), 1)
        dm.removeLabel("_boundary")
        for name, idx in cell_regions.items():
            for c in np.asarray(idx, dtype=np.int64):
                dm.setLabelValue(name, int(c), 1)
    _partition(dm, partitioner)
    if comm.getSize() > 1:
        dm.distribute(overlap=0)
    for name in names + sorted(cell_regions):
        if not dm.hasLabel(name):
            dm.createLabel(name)
        dm.labelComplete(dm.getLabel(name))
    return Mesh(dm=dm, dim=dim, boundary_regions=names, cell_regions=sorted(cell_regions))


# -- structured generators ------------------------------------------------------------

def _box_predicates(dim, lower, upper):
    tol = 1e-9 * max(u - l for l, u in zip(lower, upper))
    names = {1: [("left", "right")], 2: [("left", "right"), ("bottom", "top")],
             3: [("left", "right"), ("front", "back"), ("bottom", "top")]}[dim]
    preds = {}
    for axis, (lo_name, hi_name) in enumerate(names):
        preds[lo_name] = (lambda a, v: lambda c: np.abs(c[:, a] - v) < tol)(axis, lower[axis])
        preds[hi_name] = (lambda a, v: lambda c: np.abs(c[:, a] - v) < tol)(axis, upper[axis])
    return preds


def interval(comm, n: int, lower: float = 0.0, upper: float = 1.0, **kw) -> Mesh:
    """[lower, upper] in n equal cells; regions `left`, `right`."""
    x = np.linspace(lower, upper, n + 1)[:, None]
    cells = np.stack([np.arange(n), np.arange(1, n + 1)], axis=1)
    return from_cell_list(comm, 1, cells, x, _box_predicates(1, [lower], [upper]), **kw)


def rectangle(comm, nx: int, ny: int, lower=(0.0, 0.0), upper=(1.0, 1.0), diagonal: str = "crossed", **kw) -> Mesh:
    """Triangles on a rectangle; regions `left`, `right`, `bottom`, `top`.

    diagonal: 'right' (two triangles per square) or 'crossed' alternating, which keeps the
    mesh free of a preferred direction.
    """
    xs = np.linspace(lower[0], upper[0], nx + 1)
    ys = np.linspace(lower[1], upper[1], ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    coords = np.stack([X.ravel(), Y.ravel()], axis=1)
    vid = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = vid[:-1, :-1].ravel(), vid[1:, :-1].ravel()
    c, d = vid[1:, 1:].ravel(), vid[:-1, 1:].ravel()
    if diagonal == "crossed":
        flip = ((np.arange(nx)[:, None] + np.arange(ny)[None, :]) % 2 == 1).ravel()
    else:
        flip = np.zeros(nx * ny, bool)
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    cells = np.vstack([t1, t2])
    return from_cell_list(comm, 2, cells, coords, _box_predicates(2, lower, upper), **kw)


def box(comm, nx: int, ny: int, nz: int, lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), **kw) -> Mesh:
    """Tetrahedra on a box (six per hexahedron, Kuhn split: conforming); regions
    `left`/`right` (x), `front`/`back` (y), `bottom`/`top` (z)."""
    xs = [np.linspace(lower[i], upper[i], n + 1) for i, n in enumerate((nx, ny, nz))]
    G = np.meshgrid(*xs, indexing="ij")
    coords = np.stack([g.ravel() for g in G], axis=1)
    vid = np.arange(coords.shape[0]).reshape(nx + 1, ny + 1, nz + 1)
    corner = {}
    for i in (0, 1):
        for j in (0, 1):
            for k in (0, 1):
                corner[(i, j, k)] = vid[i:nx + i, j:ny + j, k:nz + k].ravel()
    tets = []
    import itertools
    for perm in itertools.permutations(range(3)):
        path = [(0, 0, 0)]
        cur = [0, 0, 0]
        for axis in perm:
            cur[axis] = 1
            path.append(tuple(cur))
        tets.append(np.stack([corner[p] for p in path], axis=1))
    cells = np.vstack(tets)
    return from_cell_list(comm, 3, cells, coords, _box_predicates(3, lower, upper), **kw)
