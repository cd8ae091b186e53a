"""Meshes from gmsh: a geometry built with the gmsh Python API, a .geo script or a .msh file.

Rank 0 runs gmsh and extracts the cell list, the vertex coordinates and the physical
groups (facet groups become boundary regions, cell groups cell regions, by their
physical names); `mesh.from_cell_list` then builds and distributes the DMPlex.
"""
from __future__ import annotations

import os
from typing import Callable

import numpy as np

from .mesh import Mesh, from_cell_list

# gmsh element types: (dimension, number of corner nodes) for the simplices we accept
_SIMPLEX = {1: (1, 2), 8: (1, 2), 2: (2, 3), 9: (2, 3), 4: (3, 4), 11: (3, 4)}


class MeshError(ValueError):
    pass


def _extract(gmsh, dim: int):
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    coords_all = np.asarray(xyz).reshape(-1, 3)[:, :dim]
    index = {int(t): i for i, t in enumerate(tags)}
    etypes, _, enodes = gmsh.model.mesh.getElements(dim)
    cells = []
    for et, nodes in zip(etypes, enodes):
        if et not in _SIMPLEX or _SIMPLEX[et][0] != dim:
            name = gmsh.model.mesh.getElementProperties(et)[0]
            raise MeshError(f"unsupported cell type {name!r} in a {dim}D mesh (triangles and tetrahedra are)")
        nn = gmsh.model.mesh.getElementProperties(et)[3]
        k = _SIMPLEX[et][1]
        cells.append(np.asarray(nodes, dtype=np.int64).reshape(-1, nn)[:, :k])
    if not cells:
        raise MeshError(f"the mesh has no {dim}D cells")
    cells = np.vstack(cells)
    cells = np.vectorize(index.__getitem__)(cells)
    used, inv = np.unique(cells, return_inverse=True)
    cells = inv.reshape(cells.shape)
    coords = coords_all[used]
    renum = {int(tags[u]): i for i, u in enumerate(used)}
    facet_regions, cell_regions = {}, {}
    for gdim, gtag in gmsh.model.getPhysicalGroups():
        name = gmsh.model.getPhysicalName(gdim, gtag) or f"{gdim}d_{gtag}"
        if gdim == dim - 1:
            sel = set()
            for ent in gmsh.model.getEntitiesForPhysicalGroup(gdim, gtag):
                ets, _, ens = gmsh.model.mesh.getElements(gdim, ent)
                for et, nodes in zip(ets, ens):
                    nn = gmsh.model.mesh.getElementProperties(et)[3]
                    k = dim  # corner nodes of a facet
                    arr = np.asarray(nodes, dtype=np.int64).reshape(-1, nn)[:, :k]
                    for row in arr:
                        ids = [renum.get(int(t)) for t in row]
                        if None not in ids:       # a facet of no cell (a stray line) is ignored
                            sel.add(tuple(sorted(ids)))
            facet_regions[name] = sel
        elif gdim == dim:
            cell_regions[name] = None  # filled below
    if cell_regions:
        for gdim, gtag in gmsh.model.getPhysicalGroups(dim):
            name = gmsh.model.getPhysicalName(gdim, gtag) or f"{gdim}d_{gtag}"
            ids = []
            for ent in gmsh.model.getEntitiesForPhysicalGroup(gdim, gtag):
                _, etags, _ = gmsh.model.mesh.getElements(gdim, ent)
                ids.extend(int(t) for arr in etags for t in arr)
            cell_regions[name] = ids
        # element tags -> row numbers
        all_tags = np.concatenate([np.asarray(t) for t in gmsh.model.mesh.getElements(dim)[1]])
        row = {int(t): i for i, t in enumerate(all_tags)}
        cell_regions = {k: np.array([row[t] for t in v], dtype=np.int64) for k, v in cell_regions.items()}
    _check_volumes(cells, coords, dim)
    return cells, coords, facet_regions, cell_regions


def _check_volumes(cells, coords, dim):
    X = coords[cells]
    J = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    vol = np.abs(np.linalg.det(J)) if dim > 1 else np.abs(J[:, 0, 0])
    scale = (np.ptp(coords, axis=0).max() / max(len(cells), 1) ** (1 / dim)) ** dim
    bad = np.flatnonzero(vol <= 1e-12 * scale)
    if len(bad):
        raise MeshError(f"{len(bad)} cell(s) of zero volume (the first is cell {bad[0]})")


def load(comm, source: str | Callable, dim: int, size: float | None = None, partitioner: str | None = None) -> Mesh:
    """source: a path to .geo/.msh, or a callable(gmsh) that builds geometry and physical groups."""
    rank = comm.Get_rank() if hasattr(comm, "Get_rank") else comm.getRank()
    payload, error = None, None
    if rank == 0:
        try:
            payload = _run_gmsh(source, dim, size)
        except Exception as exc:  # report on every rank, never hang the others
            error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, (MeshError, FileNotFoundError)) else str(exc)
    mpicomm = comm.tompi4py() if hasattr(comm, "tompi4py") else comm
    error = mpicomm.bcast(error, root=0)
    if error:
        raise MeshError(error)
    regions = mpicomm.bcast(sorted(payload[2]) + ["\0"] + sorted(payload[3]) if rank == 0 else None, root=0)
    sep = regions.index("\0")
    fnames, cnames = regions[:sep], regions[sep + 1:]
    if rank == 0:
        cells, coords, fregs, cregs = payload
    else:
        cells = coords = None
        fregs = {n: set() for n in fnames}
        cregs = {n: np.zeros(0, np.int64) for n in cnames}
    return from_cell_list(comm, dim, cells, coords, fregs, cregs, partitioner=partitioner)


def _run_gmsh(source, dim, size):
    import gmsh
    started = False
    if not gmsh.isInitialized():
        gmsh.initialize(interruptible=False)
        started = True
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.clear()
        if callable(source):
            source(gmsh)
            if size:
                gmsh.option.setNumber("Mesh.MeshSizeMax", size)
            gmsh.model.mesh.generate(dim)
        else:
            path = str(source)
            if not os.path.exists(path):
                raise FileNotFoundError(f"mesh file {path!r} does not exist")
            try:
                gmsh.open(path)
            except Exception as exc:
                raise MeshError(f"gmsh cannot read {path!r}: {exc}") from None
            if path.endswith(".geo"):
                if size:
                    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
                gmsh.model.mesh.generate(dim)
        return _extract(gmsh, dim)
    finally:
        gmsh.clear()
        if started:
            gmsh.finalize()


# -- shapes for 2D scenes ------------------------------------------------------------------

def disc(radius: float, centre=(0.0, 0.0)):
    """A disc; boundary region `edge`, cell region `monolayer`."""
    def build(gmsh):
        gmsh.model.add("disc")
        s = gmsh.model.occ.addDisk(centre[0], centre[1], 0.0, radius, radius)
        gmsh.model.occ.synchronize()
        curves = [c[1] for c in gmsh.model.getBoundary([(2, s)], oriented=False)]
        gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves), "edge")
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [s]), "monolayer")
    return build


def rounded_rectangle(length: float, width: float, radius: float, centre=(0.0, 0.0)):
    """A rectangle with rounded corners; boundary region `edge`, cell region `monolayer`."""
    def build(gmsh):
        gmsh.model.add("rounded_rectangle")
        s = gmsh.model.occ.addRectangle(centre[0] - length / 2, centre[1] - width / 2, 0.0, length, width,
                                        roundedRadius=radius)
        gmsh.model.occ.synchronize()
        curves = [c[1] for c in gmsh.model.getBoundary([(2, s)], oriented=False)]
        gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves), "edge")
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [s]), "monolayer")
    return build
