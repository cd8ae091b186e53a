"""Checkpoints that scale: one HDF5 file written and read in parallel through PETSc's
HDF5 viewer, each rank holding only its part.

Layout of the file (PETSc `ViewerHDF5`, each dataset a PETSc Vec with a block size):
`/vec/<name>/<field>/x` node coordinates (block = dim) and `/v` values (block = ncomp)
of the nodes each rank owns; `/cell/<name>/x` cell keys and `/v` internal variables
(block = quadrature points × components); `/meta/json` the record as bytes.

Writing: every rank writes its owned rows (collective `VecView`), no gather. Reading on any
number of ranks: `VecLoad` hands each rank a contiguous slice of rows, and a distributed
join routes each row to a directory rank chosen by a hash of its coordinates' bits, where
the nodes each rank needs are matched exactly and their values sent back (two all-to-all
exchanges). No rank ever holds more than its share of the file plus its own nodes.
Coordinates are keys bit for bit: a mesh is generated on rank 0 and migrated, so vertex
coordinates, edge midpoints (a + b)/2 and sorted-vertex cell centroids are the same bits
on every partition.

Why not DMPlex's own topologyView/sectionView/globalVectorView: those restore onto the DM
loaded from the file, while cellmig rebuilds its mesh (and boundary labels) from the config
and distributes it anew; DMGlobalToNatural needs the section to exist before
`DMPlexDistribute`, which cellmig's layout (built on the distributed mesh, with Dirichlet
constraints) does not have. The join gives the same result for any partition.
"""
from __future__ import annotations

import json
import os
import struct

import numpy as np
from petsc4py import PETSc

from .checkpoint import FORMAT, VERSION, CheckpointError, check_record

SIGNATURE = b"\x89HDF\r\n\x1a\n"


def available() -> bool:
    try:
        return bool(PETSc.Sys.hasExternalPackage("hdf5"))
    except AttributeError:
        return False


def canonical_centroids(cell_vertex_coords: np.ndarray) -> np.ndarray:
    """Cell centroids whose bits do not depend on the order of the cell's vertices."""
    if not len(cell_vertex_coords):
        return np.zeros((0, cell_vertex_coords.shape[-1]))
    return np.sort(cell_vertex_coords, axis=1).sum(axis=1) / cell_vertex_coords.shape[1]


# -- file-level check (rank 0, before HDF5 sees the file: no HDF5 error stack on stderr) ---------
def check_file(path: str) -> None:
    """Raise CheckpointError if `path` is not a complete HDF5 file (signature, superblock,
    end-of-file address against the file's size)."""
    if not os.path.exists(path):
        raise CheckpointError(f"checkpoint {path}: no such file")
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(96)
    if head[:8] != SIGNATURE:
        raise CheckpointError(f"checkpoint {path}: not an HDF5 file (truncated or not a cellmig checkpoint)")
    try:
        ver = head[8]
        if ver in (0, 1):
            so = head[13]
            off = 24 + (4 if ver == 1 else 0)
            eof = _uint(head, off + 2 * so, so)
        else:
            so = head[9]
            eof = _uint(head, 12 + 2 * so, so)
    except (IndexError, struct.error):
        raise CheckpointError(f"checkpoint {path}: truncated (the HDF5 superblock is incomplete)") from None
    if eof > size:
        raise CheckpointError(f"checkpoint {path}: truncated ({size} bytes of {eof})")


def _uint(buf: bytes, off: int, n: int) -> int:
    if off + n > len(buf):
        raise IndexError
    return int.from_bytes(buf[off:off + n], "little")


# -- writing ---------------------------------------------------------------------------------------
def _write_rows(viewer, comm, group: str, name: str, rows: np.ndarray, width: int) -> None:
    """Rows (n, width) of this rank into dataset group/name (collective; n may be 0)."""
    bs = max(int(width), 1)
    rows = np.ascontiguousarray(rows, dtype=float).reshape(len(rows), bs)
    v = PETSc.Vec().createMPI((rows.size, PETSc.DECIDE), bsize=bs, comm=comm)
    v.getArray()[:] = rows.ravel()
    v.setName(name)
    viewer.pushGroup(group)
    v.view(viewer)
    viewer.popGroup()
    v.destroy()


def write(path: str, comm, layout, vectors: dict[str, np.ndarray], cell_data: dict[str, np.ndarray],
          centroids: np.ndarray, meta: dict) -> str:
    rank = comm.Get_rank()
    record = {"format": FORMAT, "version": VERSION + 1, "container": "hdf5", "vectors": sorted(vectors),
              "fields": [f.name for f in layout.fields], "cell_data": sorted(cell_data), **meta}
    tmp = path + ".tmp"
    if rank == 0:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    comm.Barrier()
    viewer = PETSc.ViewerHDF5().create(tmp, "w", comm=PETSc.Comm(comm))
    for name in sorted(vectors):
        for f in layout.fields:
            xy, v = layout.owned_node_values(f.name, vectors[name])
            _write_rows(viewer, comm, f"/vec/{name}/{f.name}", "x", xy, layout.mesh.dim)
            _write_rows(viewer, comm, f"/vec/{name}/{f.name}", "v", v, f.ncomp)
    for k in sorted(cell_data):
        width = int(np.prod(cell_data[k].shape[1:]))
        _write_rows(viewer, comm, f"/cell/{k}", "x", centroids, layout.mesh.dim)
        _write_rows(viewer, comm, f"/cell/{k}", "v", cell_data[k], width)
    blob = np.frombuffer(json.dumps(record).encode(), dtype=np.uint8).astype(float) if rank == 0 else np.zeros(0)
    _write_rows(viewer, comm, "/meta", "json", blob, 1)
    viewer.destroy()
    comm.Barrier()
    if rank == 0:
        os.replace(tmp, path)
    comm.Barrier()
    return path


# -- reading ---------------------------------------------------------------------------------------
def _read_rows(viewer, comm, group: str, name: str) -> np.ndarray:
    v = PETSc.Vec().create(comm=PETSc.Comm(comm))
    v.setName(name)
    viewer.pushGroup(group)
    try:
        v.load(viewer)
    finally:
        viewer.popGroup()
    bs = v.getBlockSize()
    out = v.getArray().reshape(-1, bs).copy()
    v.destroy()
    return out


def _collective(comm, fn):
    """Run fn on every rank; if it fails anywhere, raise the same CheckpointError everywhere."""
    try:
        out, err = fn(), None
    except CheckpointError as exc:
        out, err = None, str(exc)
    except PETSc.Error as exc:      # PETSc's message is a stack: its last line says what
        lines = [ln.split("] ", 1)[-1].strip() for ln in str(exc).splitlines() if ln.strip()]
        out, err = None, (lines[-1] if lines else f"PETSc error {exc.ierr}")
    except (ValueError, KeyError, UnicodeDecodeError) as exc:
        out, err = None, f"{type(exc).__name__}: {exc}"
    errs = [e for e in comm.allgather(err) if e]
    if errs:
        raise CheckpointError(errs[0])
    return out


def _open(path, comm):
    err = None
    if comm.Get_rank() == 0:
        try:
            check_file(path)
        except CheckpointError as exc:
            err = str(exc)
    err = comm.bcast(err, root=0)
    if err:
        raise CheckpointError(err)
    return PETSc.ViewerHDF5().create(path, "r", comm=PETSc.Comm(comm))


def _read_meta(viewer, comm, path) -> dict:
    def get():
        rows = _read_rows(viewer, comm, "/meta", "json").ravel()
        return rows
    try:
        part = _collective(comm, get)
    except CheckpointError as exc:
        raise CheckpointError(f"checkpoint {path}: no cellmig record ({exc}); not a cellmig checkpoint") from None
    data = np.concatenate(comm.allgather(part)).astype(np.uint8).tobytes()
    try:
        meta = json.loads(data.decode())
    except (UnicodeDecodeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: its record is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a cellmig checkpoint (format {meta.get('format')!r})")
    if int(meta.get("version", 0)) > VERSION + 1:
        raise CheckpointError(f"checkpoint {path}: format version {meta['version']} is newer than this cellmig reads")
    return meta


def inspect(path: str, comm) -> dict:
    viewer = _open(path, comm)
    try:
        meta = _read_meta(viewer, comm, path)
        # read every dataset once: a damaged file fails here, not in the middle of a restart
        for name in meta["vectors"]:
            for f in meta["fields"]:
                for part in ("x", "v"):
                    _collective(comm, lambda: _read_rows(viewer, comm, f"/vec/{name}/{f}", part))
        for k in meta["cell_data"]:
            for part in ("x", "v"):
                _collective(comm, lambda: _read_rows(viewer, comm, f"/cell/{k}", part))
    except CheckpointError as exc:
        msg = str(exc)
        raise CheckpointError(msg if msg.startswith("checkpoint ") else f"checkpoint {path}: incomplete ({msg})") from None
    finally:
        viewer.destroy()
    return meta


_H = [np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F), np.uint64(0x165667B19E3779F9)]


def _owner(keys: np.ndarray, size: int) -> np.ndarray:
    u = np.ascontiguousarray(keys, dtype=float).view(np.uint64).reshape(len(keys), -1)
    h = np.zeros(len(keys), dtype=np.uint64)
    with np.errstate(over="ignore"):
        for j in range(u.shape[1]):
            h ^= u[:, j] * _H[j % 3]
            h ^= h >> np.uint64(29)
    return (h % np.uint64(size)).astype(np.int64)


def _as_struct(keys: np.ndarray) -> np.ndarray:
    d = keys.shape[1]
    dt = np.dtype([(f"f{i}", "<u8") for i in range(d)])
    return np.ascontiguousarray(keys, dtype=float).view(np.uint64).reshape(len(keys), d).copy().view(dt).ravel()


def join(comm, file_keys: np.ndarray, file_vals: np.ndarray, want: np.ndarray):
    """Values (len(want), k) of the file rows whose keys equal `want` bit for bit, and a mask
    of the wanted keys found. Collective; memory per rank O(its rows + its wants)."""
    size = comm.Get_size()
    k = file_vals.shape[1]
    d = want.shape[1] if want.ndim == 2 else file_keys.shape[1]
    fo = _owner(file_keys, size) if len(file_keys) else np.zeros(0, np.int64)
    wo = _owner(want, size) if len(want) else np.zeros(0, np.int64)
    send_f = [(file_keys[fo == r], file_vals[fo == r]) for r in range(size)]
    widx = np.arange(len(want))
    send_w = [(want[wo == r], widx[wo == r]) for r in range(size)]
    got_f = comm.alltoall(send_f)
    got_w = comm.alltoall(send_w)
    del send_f, send_w
    FK = np.vstack([a.reshape(-1, d) for a, _ in got_f])
    FV = np.vstack([b.reshape(-1, k) for _, b in got_f])
    del got_f
    sk = _as_struct(FK)
    order = np.argsort(sk, kind="stable")
    sk = sk[order]
    replies = []
    for keys, idx in got_w:
        q = _as_struct(keys.reshape(-1, d))
        pos = np.searchsorted(sk, q)
        ok = pos < len(sk)
        ok[ok] = sk[pos[ok]] == q[ok]
        vals = np.zeros((len(q), k))
        vals[ok] = FV[order[pos[ok]]]
        replies.append((idx, vals, ok))
    back = comm.alltoall(replies)
    out = np.zeros((len(want), k))
    found = np.zeros(len(want), dtype=bool)
    for idx, vals, ok in back:
        out[idx] = vals
        found[idx] = ok
    return out, found


def read(path: str, comm, layout, centroids: np.ndarray, cell_shapes: dict[str, tuple]):
    viewer = _open(path, comm)
    try:
        meta = _read_meta(viewer, comm, path)
        check_record(meta, path, layout, cell_shapes)
        bad = None
        vectors = {}
        for name in meta["vectors"]:
            U = np.zeros(layout.nlocal)
            for f in layout.fields:
                xy = _collective(comm, lambda: _read_rows(viewer, comm, f"/vec/{name}/{f.name}", "x"))
                v = _collective(comm, lambda: _read_rows(viewer, comm, f"/vec/{name}/{f.name}", "v"))
                idx, X, _ = layout.field_slices_of_local(f.name)
                vals, found = join(comm, xy, v, np.ascontiguousarray(X, dtype=float))
                if not found.all() or vals.shape[1] != idx.shape[1]:
                    bad = bad or f"field {f.name}"
                else:
                    U[idx] = vals
            vectors[name] = U
        cells = {}
        for kname, shape in cell_shapes.items():
            xy = _collective(comm, lambda: _read_rows(viewer, comm, f"/cell/{kname}", "x"))
            v = _collective(comm, lambda: _read_rows(viewer, comm, f"/cell/{kname}", "v"))
            vals, found = join(comm, xy, v, np.ascontiguousarray(centroids, dtype=float))
            width = int(np.prod(shape[1:])) if len(shape) > 1 else 1
            if not found.all() or vals.shape[1] != width:
                bad = bad or f"internal variable {kname}"
                cells[kname] = np.zeros(shape)
            else:
                cells[kname] = vals.reshape((len(centroids),) + tuple(shape[1:]))
        bad = next((b for b in comm.allgather(bad) if b), None)
        if bad:
            raise CheckpointError(f"checkpoint {path} does not match this mesh ({bad}: nodes or cells of the mesh "
                                  "are not in the file, or the shapes differ)")
    finally:
        viewer.destroy()
    return meta, vectors, cells
