"""Boundary geometry: outward unit normals at the nodes of a named boundary region.

Facet normals (area-weighted, oriented away from their cell) are summed at the nodes they
touch, over all ranks, and normalised; a node is then found by its coordinates. Used for
conditions such as "p = outward normal on the leading edges" on any mesh.
"""
from __future__ import annotations

import numpy as np

from .mesh import Mesh


def region_normals(mesh: Mesh, region: str):
    """Return normal_at(x: (n, dim)) -> (n, dim) for nodes (vertices, edge midpoints) of `region`."""
    dm, dim = mesh.dm, mesh.dim
    pts = mesh.region_points(region)
    fS, fE = dm.getHeightStratum(1)
    faces = pts[(pts >= fS) & (pts < fE)]
    xs, ns = [], []
    vS, vE = mesh.vStart, mesh.vEnd
    eS, eE = mesh.eStart, mesh.eEnd
    X = mesh.vertex_coords
    for f in faces:
        f = int(f)
        closure = dm.getTransitiveClosure(f)[0]
        verts = closure[(closure >= vS) & (closure < vE)]
        cell = int(dm.getSupport(f)[0])
        cverts = dm.getTransitiveClosure(cell)[0]
        cverts = cverts[(cverts >= vS) & (cverts < vE)]
        c = X[cverts - vS].mean(axis=0)
        fx = X[verts - vS]
        mid = fx.mean(axis=0)
        if dim == 1:
            n = np.sign(mid - c)
        elif dim == 2:
            t = fx[1] - fx[0]
            n = np.array([t[1], -t[0]])
        else:
            n = np.cross(fx[1] - fx[0], fx[2] - fx[0])
        if np.dot(n, mid - c) < 0:
            n = -n
        nodes = [X[v - vS] for v in verts]
        if dim == 2:
            nodes.append(mid)                         # the face is the edge: its P2 node
        elif dim == 3:
            edges = closure[(closure >= eS) & (closure < eE)]
            nodes += [X[np.asarray(dm.getCone(int(e))) - vS].mean(axis=0) for e in edges]
        for x in nodes:
            xs.append(x)
            ns.append(n)
    xs = np.array(xs).reshape(-1, dim)
    ns = np.array(ns, dtype=float).reshape(-1, dim)
    allx = np.vstack(mesh.comm.allgather(xs))
    alln = np.vstack(mesh.comm.allgather(ns))
    if len(allx) == 0:
        raise ValueError(f"boundary region {region!r} has no facets")
    key = np.round(allx / (1e-9 * max(1.0, np.abs(allx).max())))
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    nsum = np.zeros((len(uniq), dim))
    np.add.at(nsum, inv, alln)
    xu = np.zeros((len(uniq), dim))
    xu[inv] = allx
    nsum /= np.linalg.norm(nsum, axis=1, keepdims=True)
    from scipy.spatial import cKDTree   # slow to import: only where needed
    tree = cKDTree(xu)

    def normal_at(x, t=0.0):
        _, i = tree.query(np.asarray(x, float).reshape(-1, dim))
        return nsum[i]
    return normal_at
