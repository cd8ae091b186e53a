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


def atomic_write(path: str, content) -> None:
    """Write beside, then rename: a failed write (a full disk) leaves the old file intact.
    `content`: text, or a list of bytes written one after the other."""
    tmp = path + ".tmp"
    try:
        if isinstance(content, str):
            with open(tmp, "w") as fh:
                fh.write(content)
        else:
            with open(tmp, "wb") as fh:
                for chunk in content:
                    fh.write(chunk)
        os.replace(tmp, path)
    except OSError:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


def _vtk_components(arr) -> np.ndarray:
    """Float64 values as VTK shows them: scalars 1D, vectors of 2 padded to 3 components."""
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 2 and 1 < arr.shape[1] < 3:
        arr = np.hstack([arr, np.zeros((len(arr), 3 - arr.shape[1]))])
    if arr.ndim == 2 and arr.shape[1] == 1:
        arr = arr[:, 0]
    return np.ascontiguousarray(arr)


_BLOCK = 1 << 15      # bytes per zlib block, as vtkZLibDataCompressor writes them


def _compressed(data: bytes) -> bytes:
    """One array of VTK's appended data: the UInt64 header (blocks, block size, last block's
    size, each block's compressed size), then the zlib-compressed blocks."""
    import zlib
    blocks = [zlib.compress(data[i:i + _BLOCK], 1) for i in range(0, len(data), _BLOCK)] or [zlib.compress(b"", 1)]
    last = len(data) - (len(blocks) - 1) * _BLOCK
    head = np.array([len(blocks), _BLOCK, last] + [len(b) for b in blocks], dtype="<u8").tobytes()
    return head + b"".join(blocks)


def quoteattr(text: str) -> str:
    """An XML attribute value, quoted (xml.sax.saxutils.quoteattr's escapes for our names; that
    module imports urllib and ssl, a cost at every run's start)."""
    return '"' + (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
                  .replace('"', "&quot;").replace("\n", "&#10;").replace("\r", "&#13;").replace("\t", "&#9;")) + '"'


def _write_vtu(path: str, xyz: np.ndarray, conn: np.ndarray, cell_type: int, point: list, cell: list) -> None:
    """A VTK XML unstructured grid (.vtu), appended raw zlib-compressed data: the file vtk's
    vtkXMLUnstructuredGridWriter writes, without importing vtk (its import alone
    would be a large part of a short run). Written beside and renamed."""
    nc, nn = conn.shape
    arrays = []              # (xml attributes, bytes)

    def add(attrs: str, arr: np.ndarray):
        arrays.append((attrs, _compressed(np.ascontiguousarray(arr).tobytes())))

    def data_xml(items):
        for name, v in items:
            comps = 1 if v.ndim == 1 else v.shape[1]
            add(f'type="Float64" Name={quoteattr(str(name))} NumberOfComponents="{comps}"', v.astype("<f8"))
    data_xml(point)
    n_point = len(arrays)
    data_xml(cell)
    n_cell = len(arrays)
    add('type="Float64" NumberOfComponents="3"', np.asarray(xyz, "<f8"))
    add('type="Int64" Name="connectivity"', conn.astype("<i8").ravel())
    add('type="Int64" Name="offsets"', np.arange(nn, (nc + 1) * nn, nn, dtype="<i8")[:nc])
    add('type="UInt8" Name="types"', np.full(nc, cell_type, dtype=np.uint8))
    offsets = np.concatenate([[0], np.cumsum([len(b) for _, b in arrays])])

    def tags(lo, hi, indent="        "):
        return "".join(f'{indent}<DataArray {arrays[i][0]} format="appended" offset="{offsets[i]}"/>\n'
                       for i in range(lo, hi))
    head = ('<?xml version="1.0"?>\n'
            '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64" '
            'compressor="vtkZLibDataCompressor">\n  <UnstructuredGrid>\n'
            f'    <Piece NumberOfPoints="{len(xyz)}" NumberOfCells="{nc}">\n'
            f'      <PointData>\n{tags(0, n_point)}      </PointData>\n'
            f'      <CellData>\n{tags(n_point, n_cell)}      </CellData>\n'
            f'      <Points>\n{tags(n_cell, n_cell + 1)}      </Points>\n'
            f'      <Cells>\n{tags(n_cell + 1, n_cell + 4)}      </Cells>\n'
            '    </Piece>\n  </UnstructuredGrid>\n  <AppendedData encoding="raw">\n   _')
    tail = "\n  </AppendedData>\n</VTKFile>\n"
    atomic_write(path, [head.encode()] + [b for _, b in arrays] + [tail.encode()])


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
        m = self.layout.mesh
        point = [(f.name, self.point_values(U, f.name)) for f in self.layout.fields]
        point += list((extra_point or {}).items())
        cell = [("rank", np.full(len(self.conn), self.rank, dtype=float))] + list((extra_cell or {}).items())
        point = [(k, _vtk_components(v)) for k, v in point]
        cell = [(k, _vtk_components(v)) for k, v in cell]
        piece = self._piece_name(step, self.rank if self.size > 1 else None)
        _write_vtu(os.path.join(self.dir, piece), self.xyz, self.conn, _VTK_CELL[(m.dim, self.degree)], point, cell)
        # the arrays for the .pvtu (names and component counts, the same on all ranks)
        arrays = [(k, 1 if v.ndim == 1 else v.shape[1]) for k, v in point]
        carrays = [(k, 1 if v.ndim == 1 else v.shape[1]) for k, v in cell]
        self.comm.Barrier()
        if self.size > 1:
            name = f"{self.base}/{self.base}_{step:06d}.pvtu"
            if self.rank == 0:
                atomic_write(os.path.join(self.dir, name), self._pvtu(step, arrays, carrays))
        else:
            name = piece
        self.entries.append((t, name))
        if self.rank == 0:
            atomic_write(os.path.join(self.dir, f"{self.base}.pvd"), self._pvd())
        return name

    def _pvtu(self, step, arrays, carrays) -> str:
        def decl(lst):
            return "".join(f'      <PDataArray type="Float64" Name={quoteattr(str(n))} NumberOfComponents="{c}"/>\n'
                           for n, c in lst)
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
