"""ParaView output: a `.pvd` time series of `.vtu` (1 rank) or `.pvtu` (one piece a rank).

Each rank writes its own cells and the vertices (and, for P2, edge nodes) they touch, as
linear or quadratic VTK cells, so P2 data is kept, not dropped. P1 fields written on a
quadratic grid are interpolated linearly to the edge nodes. The `.pvtu` and `.pvd` XML are
written by rank 0 (vtk's own parallel writer needs an MPI controller), and the `.pvd` is
rewritten atomically after every step, so a run killed half way still opens.
"""
from __future__ import annotations

import os
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:   # an annotation only: importing this module (the writer's registration) needs no PETSc
    from .fields import FieldLayout

_VTK_CELL = {(1, 1): 3, (2, 1): 5, (3, 1): 10, (1, 2): 21, (2, 2): 22, (3, 2): 24}


def _atomic_write(path: str, text: str) -> None:
    """Write beside, then rename: a failed write (a full disk) leaves the old file intact."""
    tmp = path + ".tmp"
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


class VTKSeries:
    """The default output writer ("vtk"): write(step, t, U), restore_entries(entries), entries."""

    def __init__(self, directory: str, layout: FieldLayout, basename: str = "fields"):
        self.dir = directory
        self.layout = layout
        self.base = basename
        self.comm = layout.mesh.comm
        self.rank, self.size = self.comm.Get_rank(), self.comm.Get_size()
        self.entries: list[tuple[float, str]] = []
        if self.rank == 0:
            os.makedirs(os.path.join(directory, basename), exist_ok=True)
        self.comm.Barrier()
        self._build_grid()

    def _build_grid(self):
        lay, m = self.layout, self.layout.mesh
        self.degree = max(f.degree for f in lay.fields)
        p2 = [f for f in lay.fields if f.degree == 2]
        if self.degree == 2:
            node_pts = lay.node_points[p2[0].name]
        else:
            node_pts = m.cell_vertices
        uniq, inv = np.unique(node_pts, return_inverse=True)
        self.points = uniq                         # mesh points carrying output nodes
        self.conn = inv.reshape(node_pts.shape)    # (nc, nnodes) into self.points
        xyz = np.zeros((len(uniq), 3))
        xyz[:, : m.dim] = lay.point_coords(uniq)
        self.xyz = xyz
        self.is_vertex = (uniq >= m.vStart) & (uniq < m.vEnd)
        # For P1 fields on a quadratic grid: the two vertices of each edge node.
        if self.degree == 2 and (~self.is_vertex).any():
            cones = np.array([m.dm.getCone(int(p)) for p in uniq[~self.is_vertex]])
            pos = {int(p): i for i, p in enumerate(uniq)}
            self.edge_ends = np.vectorize(pos.__getitem__)(cones)
        else:
            self.edge_ends = np.zeros((0, 2), int)
        self.offsets = {}
        for f in lay.fields:
            pts = uniq if f.degree == 2 else uniq[self.is_vertex]
            self.offsets[f.name] = lay.point_offsets(f.name, pts)

    def point_values(self, U: np.ndarray, name: str) -> np.ndarray:
        """A field's values at the output points, (npoints, ncomp)."""
        f = self.layout.fields[self.layout.index[name]]
        off = self.offsets[name]
        vals = U[off[:, None] + np.arange(f.ncomp)[None, :]]
        if f.degree == 2 or self.degree == 1:
            return vals
        out = np.zeros((len(self.points), f.ncomp))
        out[self.is_vertex] = vals
        vpos = np.cumsum(self.is_vertex) - 1   # output point -> row in vals
        out[~self.is_vertex] = 0.5 * (vals[vpos[self.edge_ends[:, 0]]] + vals[vpos[self.edge_ends[:, 1]]])
        return out

    def _piece_name(self, step: int, rank: int | None = None) -> str:
        if rank is None:
            return f"{self.base}/{self.base}_{step:06d}.vtu"
        return f"{self.base}/{self.base}_{step:06d}_{rank}.vtu"

    def write(self, step: int, t: float, U: np.ndarray, extra_point: dict | None = None,
              extra_cell: dict | None = None) -> str:
        """Write one time level from the local array U (ghosts and BC values filled)."""
        from vtkmodules.util import numpy_support as ns
        from vtkmodules.vtkCommonCore import vtkPoints
        from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkUnstructuredGrid
        from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

        m = self.layout.mesh
        grid = vtkUnstructuredGrid()
        pts = vtkPoints()
        pts.SetData(ns.numpy_to_vtk(np.ascontiguousarray(self.xyz), deep=True))
        grid.SetPoints(pts)
        nnode = self.conn.shape[1]
        cells = vtkCellArray()
        offsets = np.arange(0, (len(self.conn) + 1) * nnode, nnode, dtype=np.int64)
        cells.SetData(ns.numpy_to_vtkIdTypeArray(offsets, deep=True),
                      ns.numpy_to_vtkIdTypeArray(self.conn.astype(np.int64).ravel(), deep=True))
        grid.SetCells(_VTK_CELL[(m.dim, self.degree)], cells)
        pd, cd = grid.GetPointData(), grid.GetCellData()

        def add(target, name, arr):
            arr = np.asarray(arr, dtype=float)
            if arr.ndim == 2 and 1 < arr.shape[1] < 3:
                arr = np.hstack([arr, np.zeros((len(arr), 3 - arr.shape[1]))])
            if arr.ndim == 2 and arr.shape[1] == 1:
                arr = arr[:, 0]
            v = ns.numpy_to_vtk(np.ascontiguousarray(arr), deep=True)
            v.SetName(name)
            target.AddArray(v)

        for f in self.layout.fields:
            add(pd, f.name, self.point_values(U, f.name))
        for k, v in (extra_point or {}).items():
            add(pd, k, v)
        add(cd, "rank", np.full(len(self.conn), self.rank, dtype=float))
        for k, v in (extra_cell or {}).items():
            add(cd, k, v)

        piece = self._piece_name(step, self.rank if self.size > 1 else None)
        w = vtkXMLUnstructuredGridWriter()
        w.SetFileName(os.path.join(self.dir, piece))
        w.SetInputData(grid)
        w.SetDataModeToAppended()
        w.SetCompressorTypeToZLib()
        w.Write()
        # Describe the arrays for the .pvtu (names and component counts, same on all ranks).
        arrays = [(pd.GetArray(i).GetName(), pd.GetArray(i).GetNumberOfComponents()) for i in range(pd.GetNumberOfArrays())]
        carrays = [(cd.GetArray(i).GetName(), cd.GetArray(i).GetNumberOfComponents()) for i in range(cd.GetNumberOfArrays())]
        self.comm.Barrier()
        if self.size > 1:
            name = f"{self.base}/{self.base}_{step:06d}.pvtu"
            if self.rank == 0:
                _atomic_write(os.path.join(self.dir, name), self._pvtu(step, arrays, carrays))
        else:
            name = piece
        self.entries.append((t, name))
        if self.rank == 0:
            _atomic_write(os.path.join(self.dir, f"{self.base}.pvd"), self._pvd())
        return name

    def _pvtu(self, step, arrays, carrays) -> str:
        def decl(lst):
            return "".join(f'      <PDataArray type="Float64" Name="{n}" NumberOfComponents="{c}"/>\n' for n, c in lst)
        pieces = "".join(f'    <Piece Source="{os.path.basename(self._piece_name(step, r))}"/>\n' for r in range(self.size))
        return ('<?xml version="1.0"?>\n'
                '<VTKFile type="PUnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
                '  <PUnstructuredGrid GhostLevel="0">\n'
                f'    <PPointData>\n{decl(arrays)}    </PPointData>\n'
                f'    <PCellData>\n{decl(carrays)}    </PCellData>\n'
                '    <PPoints>\n      <PDataArray type="Float64" NumberOfComponents="3"/>\n    </PPoints>\n'
                f'{pieces}  </PUnstructuredGrid>\n</VTKFile>\n')

    def _pvd(self) -> str:
        ds = "".join(f'    <DataSet timestep="{t:.12g}" group="" part="0" file="{f}"/>\n' for t, f in self.entries)
        return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                f'  <Collection>\n{ds}  </Collection>\n</VTKFile>\n')

    def restore_entries(self, entries: Sequence[tuple[float, str]]) -> None:
        """Continue an existing series (restart): keep the entries written before."""
        self.entries = list(entries)
