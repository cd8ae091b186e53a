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

import contextlib
import errno
import json
import os
import struct

import numpy as np
from petsc4py import PETSc

from .checkpoint_base import (CHECKED_FROM, FORMAT, VERSION, CheckpointError, as_hex, check_record, check_room, checksum,
                              damaged, on_every_rank, plain_file, remove_quietly, total_checksums)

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
    plain_file(path)
    size = os.path.getsize(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(96)
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({exc.strerror})") from None
    if head[:8] != SIGNATURE:
        raise CheckpointError(f"checkpoint {path}: its first bytes are not HDF5's signature: the file is damaged, "
                              "truncated or is not a cellmig checkpoint")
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


_QUIET = []


def quiet_hdf5() -> None:
    """Stop the HDF5 library printing its error stack (dozens of lines on stderr for one
    failure: a full disk, a damaged file): cellmig says what failed in one line. Best effort,
    on the library PETSc loaded, once a process."""
    if _QUIET:
        return
    _QUIET.append(True)
    import ctypes
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted({ln.split()[-1] for ln in fh if "/libhdf5" in ln and ".so" in ln})
    except OSError:
        return
    for lib in libs:
        try:
            ctypes.CDLL(lib).H5Eset_auto2(ctypes.c_int64(0), None, None)    # H5E_DEFAULT: the default stack
        except (OSError, AttributeError):
            pass


# -- writing ---------------------------------------------------------------------------------------
# Room asked of the file system beyond the datasets' values: HDF5's superblock, groups, object
# headers and PETSc's attributes (a few kB a dataset), with a margin for the file system's blocks
OVERHEAD_BYTES = 64 * 1024
OVERHEAD_PER_DATASET = 8 * 1024


def _write_rows(viewer, comm, group: str, name: str, rows: np.ndarray, width: int) -> int:
    """Rows (n, width) of this rank into dataset group/name (collective; n may be 0); returns
    this rank's partial checksum of the dataset."""
    bs = max(int(width), 1)
    rows = np.ascontiguousarray(rows, dtype=float).reshape(len(rows), bs)
    v = PETSc.Vec().createMPI((rows.size, PETSc.DECIDE), bsize=bs, comm=comm)
    try:
        v.getArray()[:] = rows.ravel()
        v.setName(name)
        viewer.pushGroup(group)
        try:
            v.view(viewer)
        finally:
            viewer.popGroup()
        return checksum(rows, v.getOwnershipRange()[0])
    finally:
        v.destroy()


def _datasets(layout, vectors: dict, cell_data: dict, centroids: np.ndarray) -> list:
    """(group, name, local rows, width) of every dataset but the record, in the file's order."""
    out = []
    for name in sorted(vectors):
        for f in layout.fields:
            xy, v = layout.owned_node_values(f.name, vectors[name])
            out += [(f"/vec/{name}/{f.name}", "x", xy, layout.mesh.dim), (f"/vec/{name}/{f.name}", "v", v, f.ncomp)]
    for k in sorted(cell_data):
        width = int(np.prod(cell_data[k].shape[1:]))
        out += [(f"/cell/{k}", "x", centroids, layout.mesh.dim), (f"/cell/{k}", "v", cell_data[k], width)]
    return out


def _sum_rows(value: int) -> np.ndarray:
    """A 64-bit checksum as four 16-bit numbers, each exact in a float64 dataset."""
    return np.array([(int(value) >> s) & 0xFFFF for s in (48, 32, 16, 0)], dtype=float)


def _sum_value(rows: np.ndarray) -> int | None:
    r = np.asarray(rows, dtype=float).ravel()
    if r.shape != (4,) or not np.all((r >= 0) & (r <= 0xFFFF) & (r == np.floor(r))):
        return None
    return sum(int(x) << s for x, s in zip(r, (48, 32, 16, 0)))


def _agreed(comm, path: str, need: int, fn):
    """Run a collective write step on every rank; an error on any rank (PETSc's, the HDF5
    library's, the file system's) becomes the same OSError on every rank: ENOSPC where the
    file system has no room left for the checkpoint, else the file system's error or EIO."""
    try:
        out, err = fn(), None
    except OSError as exc:
        out, err = None, (exc.errno or errno.EIO, exc.strerror or str(exc))
    except PETSc.Error as exc:
        out, err = None, (errno.EIO, f"the checkpoint could not be written ({_petsc_message(exc)})")
    errs = [e for e in comm.allgather(err) if e] if comm.Get_size() > 1 else [e for e in [err] if e]
    if errs:
        check_room(comm, path, need)      # ENOSPC where the disk filled during the write
        raise on_every_rank(OSError(errs[0][0], errs[0][1], path))
    return out


def _room_needed(comm, sets: list, record: dict) -> int:
    """Bytes the checkpoint file will take, at most: every dataset's values (8 bytes each), the
    record (8 bytes a character, with room for the checksums) and HDF5's own structures."""
    values = comm.allreduce(int(sum(np.size(rows) for _, _, rows, _ in sets)))
    text = len(json.dumps(record, default=str)) + 64 * (len(sets) + 1)
    return 8 * (values + text) + OVERHEAD_BYTES + OVERHEAD_PER_DATASET * (len(sets) + 2)


def _prepare(path: str, tmp: str) -> None:
    """The folder, and no partial file of an earlier write that died (its space counts)."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    remove_quietly(tmp)


def write(path: str, comm, layout, vectors: dict[str, np.ndarray], cell_data: dict[str, np.ndarray],
          centroids: np.ndarray, meta: dict) -> str:
    """Write the checkpoint beside (`path`.tmp) and rename it; on a full disk or a failed write
    raise OSError on every rank, the partial file removed and the previous checkpoint intact."""
    rank = comm.Get_rank()
    record = {"format": FORMAT, "version": VERSION + 1, "container": "hdf5", "vectors": sorted(vectors),
              "fields": [f.name for f in layout.fields], "cell_data": sorted(cell_data), **meta}
    tmp = path + ".tmp"
    sets = _datasets(layout, vectors, cell_data, centroids)
    need = _room_needed(comm, sets, record)
    _agreed(comm, tmp, need, lambda: _prepare(path, tmp) if rank == 0 else None)
    check_room(comm, tmp, need)
    quiet_hdf5()
    viewer = None
    try:
        viewer = PETSc.ViewerHDF5()
        _agreed(comm, tmp, need, lambda: viewer.create(tmp, "w", comm=PETSc.Comm(comm)))
        partials = [_agreed(comm, tmp, need, lambda: _write_rows(viewer, comm, g, n, rows, w))
                    for g, n, rows, w in sets]
        record["checksums"] = {f"{g}/{n}": as_hex(c) for (g, n, _, _), c in zip(sets, total_checksums(comm, partials))}
        blob = np.frombuffer(json.dumps(record).encode(), dtype=np.uint8).astype(float) if rank == 0 else np.zeros(0)
        code = _agreed(comm, tmp, need, lambda: _write_rows(viewer, comm, "/meta", "json", blob, 1))
        code = total_checksums(comm, [code])[0]
        _agreed(comm, tmp, need, lambda: _write_rows(viewer, comm, "/meta", "sum",
                                                     _sum_rows(code) if rank == 0 else np.zeros(0), 1))
        _agreed(comm, tmp, need, viewer.destroy)          # closing flushes: a full disk may show only here
        viewer = None
        _agreed(comm, tmp, need, lambda: os.replace(tmp, path) if rank == 0 else None)
    except OSError:
        _abandon(comm, viewer, tmp)
        raise
    return path


def _keep_forever(obj) -> None:
    """A PETSc object whose destruction failed (HDF5 cannot close its file) is never freed:
    Python would destroy it again at exit, fail the same way and print PETSc's error stack."""
    import ctypes
    ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))


def _abandon(comm, viewer, tmp: str) -> None:
    """After a failed write: the partial file emptied first (its space back, so closing the
    HDF5 file, which flushes, can succeed instead of failing again at exit), then closed and
    removed (collective)."""
    if comm.Get_rank() == 0:
        try:
            os.truncate(tmp, 0)
        except OSError:
            pass
    comm.Barrier()
    if viewer is not None:
        try:
            viewer.destroy()
        except PETSc.Error:
            _keep_forever(viewer)
    comm.Barrier()
    if comm.Get_rank() == 0:
        remove_quietly(tmp)
    comm.Barrier()


# -- reading ---------------------------------------------------------------------------------------
def _read_rows(viewer, comm, group: str, name: str) -> tuple[np.ndarray, int]:
    """This rank's slice of dataset group/name and its partial checksum (collective)."""
    v = PETSc.Vec().create(comm=PETSc.Comm(comm))
    try:
        v.setName(name)
        viewer.pushGroup(group)
        try:
            v.load(viewer)
        finally:
            viewer.popGroup()
        bs = v.getBlockSize()
        out = v.getArray().reshape(-1, bs).copy()
        return out, checksum(out, v.getOwnershipRange()[0])
    finally:
        v.destroy()


def _collective(comm, fn):
    """Run fn on every rank; if it fails anywhere, raise the same CheckpointError everywhere."""
    try:
        out, err = fn(), None
    except CheckpointError as exc:
        out, err = None, str(exc)
    except PETSc.Error as exc:
        out, err = None, _petsc_message(exc)
    except (ValueError, KeyError, UnicodeDecodeError) as exc:
        out, err = None, f"{type(exc).__name__}: {exc}"
    errs = [e for e in comm.allgather(err) if e]
    if errs:
        raise CheckpointError(errs[0])
    return out


@contextlib.contextmanager
def _reading(path: str, comm):
    """The checkpoint opened for reading (collective); closed after, a failure to close it
    (HDF5 meets damaged structures) the same CheckpointError on every rank."""
    viewer = _open(path, comm)
    try:
        yield viewer
    except BaseException:
        _close(viewer)
        raise
    err = _close(viewer)
    errs = [e for e in comm.allgather(err) if e] if comm.Get_size() > 1 else [e for e in [err] if e]
    if errs:
        raise CheckpointError(f"checkpoint {path}: damaged: HDF5 cannot close it ({errs[0]})")


def _close(viewer) -> str | None:
    try:
        viewer.destroy()
        return None
    except PETSc.Error as exc:
        _keep_forever(viewer)
        return _petsc_message(exc)


def _petsc_message(exc) -> str:
    """PETSc's message is a stack: its last line says what."""
    lines = [ln.split("] ", 1)[-1].strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else f"PETSc error {exc.ierr}"


def _open(path, comm):
    quiet_hdf5()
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
    """The record, checked against its checksum (/meta/sum) before it is parsed."""
    try:
        part, psum = _collective(comm, lambda: _read_rows(viewer, comm, "/meta", "json"))
    except CheckpointError as exc:
        raise CheckpointError(f"checkpoint {path}: no cellmig record ({exc}); not a cellmig checkpoint") from None
    code = total_checksums(comm, [psum])[0]
    try:
        rows = _collective(comm, lambda: _read_rows(viewer, comm, "/meta", "sum"))[0]
    except CheckpointError:
        rows = None                       # written before records had checksums
    stored = None if rows is None else _sum_value(np.concatenate(comm.allgather(rows.ravel())))
    if rows is not None and stored != code:
        raise damaged(path, "/meta/json (the record)")
    data = np.concatenate(comm.allgather(part.ravel())).astype(np.uint8).tobytes()
    try:
        meta = json.loads(data.decode())
    except (UnicodeDecodeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path}: its record is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path}: not a cellmig checkpoint (format {meta.get('format')!r})")
    if int(meta.get("version", 0)) > VERSION + 1:
        raise CheckpointError(f"checkpoint {path}: format version {meta['version']} is newer than this cellmig reads")
    checked = int(meta.get("version", 0)) >= CHECKED_FROM + 1
    if checked and (stored is None or not isinstance(meta.get("checksums"), dict)):
        raise CheckpointError(f"checkpoint {path}: format version {meta['version']} but no checksums: the file is "
                              "damaged")
    meta["verified"] = checked
    return meta


class _Sums:
    """Partial checksums of the datasets read, compared with the record's once all are read
    (one collective for all)."""

    def __init__(self, path: str, meta: dict):
        self.path, self.meta, self.names, self.partials = path, meta, [], []

    def read(self, viewer, comm, group: str, name: str) -> np.ndarray:
        rows, psum = _collective(comm, lambda: _read_rows(viewer, comm, group, name))
        self.names.append(f"{group}/{name}")
        self.partials.append(psum)
        return rows

    def check(self, comm) -> None:
        totals = total_checksums(comm, self.partials)
        if not self.meta.get("verified"):
            return
        want = self.meta["checksums"]
        for name, code in zip(self.names, totals):
            if want.get(name) != as_hex(code):
                raise damaged(self.path, name)


def inspect(path: str, comm) -> dict:
    try:
        with _reading(path, comm) as viewer:
            meta = _inspect(viewer, comm, path)
    except CheckpointError as exc:
        msg = str(exc)
        if not msg.startswith("checkpoint "):
            msg = f"checkpoint {path}: damaged or incomplete ({msg})"
        raise CheckpointError(msg) from None
    return meta


def _inspect(viewer, comm, path: str) -> dict:
    meta = _read_meta(viewer, comm, path)
    # read every dataset once: a damaged file fails here, not in the middle of a restart
    sums = _Sums(path, meta)
    for name in meta["vectors"]:
        for f in meta["fields"]:
            for part in ("x", "v"):
                sums.read(viewer, comm, f"/vec/{name}/{f}", part)
    for k in meta["cell_data"]:
        for part in ("x", "v"):
            sums.read(viewer, comm, f"/cell/{k}", part)
    sums.check(comm)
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
    with _reading(path, comm) as viewer:
        return _read(viewer, comm, path, layout, centroids, cell_shapes)


def _read(viewer, comm, path: str, layout, centroids: np.ndarray, cell_shapes: dict[str, tuple]):
    meta = _read_meta(viewer, comm, path)
    check_record(meta, path, layout, cell_shapes)
    sums = _Sums(path, meta)
    bad = None
    vectors = {}
    for name in meta["vectors"]:
        U = np.zeros(layout.nlocal)
        for f in layout.fields:
            xy = sums.read(viewer, comm, f"/vec/{name}/{f.name}", "x")
            v = sums.read(viewer, comm, f"/vec/{name}/{f.name}", "v")
            idx, X, _ = layout.field_slices_of_local(f.name)
            vals, found = join(comm, xy, v, np.ascontiguousarray(X, dtype=float))
            if not found.all() or vals.shape[1] != idx.shape[1]:
                bad = bad or f"field {f.name}"
            else:
                U[idx] = vals
        vectors[name] = U
    cells = {}
    for kname, shape in cell_shapes.items():
        xy = sums.read(viewer, comm, f"/cell/{kname}", "x")
        v = sums.read(viewer, comm, f"/cell/{kname}", "v")
        vals, found = join(comm, xy, v, np.ascontiguousarray(centroids, dtype=float))
        width = int(np.prod(shape[1:])) if len(shape) > 1 else 1
        if not found.all() or vals.shape[1] != width:
            bad = bad or f"internal variable {kname}"
            cells[kname] = np.zeros(shape)
        else:
            cells[kname] = vals.reshape((len(centroids),) + tuple(shape[1:]))
    sums.check(comm)      # a damaged file first: its damage may also look like another mesh
    bad = next((b for b in comm.allgather(bad) if b), None)
    if bad:
        raise CheckpointError(f"checkpoint {path} does not match this mesh ({bad}: nodes or cells of the mesh "
                              "are not in the file, or the shapes differ)")
    return meta, vectors, cells
