"""Checkpoint files: named nodal vectors, cell-wise internal variables and a JSON record.

Two containers with the same content: `last.h5` (checkpoint_h5.py: written and read in
parallel through PETSc's HDF5 viewer, each rank its part; the default where PETSc has
HDF5) and `last.npz` (below: gathered on rank 0; the fallback without HDF5, and the
format of older runs). `write`, `read` and `inspect` choose by the file's name / content;
what both containers share is in checkpoint_base.py.

The `.npz` container, written by rank 0: every nodal vector (the solution and the integrator's
previous solutions) as node coordinates + values per field, internal variables (arrays of
shape (cells, quadrature points, ...)) with the cell centroids, and `meta` (JSON: format,
version, time, step, the integrator's scalars, whatever the caller adds). Nodes and cells
are matched by coordinates on reading, so a run may restart on another number of ranks
(another partition); on the same mesh and rank count the values come back bit for bit (and
the partition is the same: core/mesh.py resets PT-Scotch's random generator before each).

Reading is collective and never a traceback for a bad file: rank 0 validates the whole
file (zip structure, every array readable, the record, the fields and internal variables
this problem needs, the mesh) and every rank raises the same `CheckpointError` naming the
file and what is wrong.

Integrity: from format version 3 (4 in HDF5) the record lists a checksum of every dataset
(`checksum` in checkpoint_base.py) and the record's own checksum is stored beside it, so a flipped bit in
the data is an error on reading, not a restart that silently continues from other numbers.
The sum runs over the datasets' global element indices, so the partial sums of the ranks
of any partition add to the same number: a file written on 2 ranks is checked on 1 or 3.
Files written before have no checksums: they are read, and `verified` is False in the
record returned.
"""
from __future__ import annotations

import json
import os
import zipfile
import zlib

import numpy as np

from .checkpoint_base import (CHECKED_FROM, FORMAT, VERSION, CheckpointError, as_hex, check_record, checksum,
                              damaged, on_every_rank, plain_file, remove_quietly)


def default_path(directory: str) -> str:
    from . import checkpoint_h5
    return os.path.join(directory, "last.h5" if checkpoint_h5.available() else "last.npz")


def find(directory: str) -> str | None:
    """The newest of directory/last.h5 and directory/last.npz, or None."""
    have = [os.path.join(directory, n) for n in ("last.h5", "last.npz") if os.path.exists(os.path.join(directory, n))]
    return max(have, key=os.path.getmtime) if have else None


def _is_hdf5(path: str, comm) -> bool:
    """Collective: which container `path` is. An HDF5 or a zip (.npz) signature decides;
    a file with neither is read as its name says (last.h5 with a damaged first byte is a
    damaged HDF5 file, not an .npz). Raises CheckpointError on every rank for no file."""
    from .checkpoint_h5 import SIGNATURE
    kind = err = None
    if comm.Get_rank() == 0:
        try:
            plain_file(path)
            with open(path, "rb") as fh:
                head = fh.read(8)
            kind = head == SIGNATURE or (not head.startswith(b"PK") and path.endswith(".h5"))
        except CheckpointError as exc:
            err = str(exc)
        except OSError as exc:
            err = f"checkpoint {path}: cannot be read ({exc.strerror})"
    kind, err = comm.bcast((kind, err), root=0)
    if err:
        raise CheckpointError(err)
    return kind


def write(path: str, comm, layout, vectors: dict[str, np.ndarray], cell_data: dict[str, np.ndarray],
          centroids: np.ndarray, meta: dict) -> str | None:
    """Write `vectors` (local arrays of the layout, ghosts included) and `cell_data`
    (arrays over the local cells, keyed by `centroids`); atomic (written beside, renamed).
    A path ending in .h5: in parallel by PETSc's HDF5 viewer; else gathered on rank 0."""
    if path.endswith(".h5"):
        from . import checkpoint_h5
        return checkpoint_h5.write(path, comm, layout, vectors, cell_data, centroids, meta)
    rank = comm.Get_rank()
    data = {}
    for name, U in vectors.items():
        for f in layout.fields:
            xy, v = layout.owned_node_values(f.name, U)
            g = comm.gather((xy, v), root=0)
            if rank == 0:
                data[f"vec:{name}:{f.name}:x"] = np.vstack([a for a, _ in g])
                data[f"vec:{name}:{f.name}:v"] = np.vstack([b for _, b in g])
    for k, v in cell_data.items():
        g = comm.gather((centroids, v), root=0)
        if rank == 0:
            data[f"cell:{k}:x"] = np.vstack([c for c, _ in g])
            data[f"cell:{k}:v"] = np.concatenate([b for _, b in g])
    err = None
    if rank == 0:
        sums = {k: as_hex(checksum(a)) for k, a in data.items()}
        record = {"format": FORMAT, "version": VERSION, "vectors": sorted(vectors),
                  "fields": [f.name for f in layout.fields], "cell_data": sorted(cell_data), "checksums": sums, **meta}
        text = json.dumps(record)
        tmp = path + ".tmp.npz"
        try:
            os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
            np.savez(tmp, meta=text, meta_sum=np.array([checksum(_text_bytes(text))], dtype=np.uint64), **data)
            os.replace(tmp, path)
        except OSError as exc:
            remove_quietly(tmp)
            err = (exc.errno, exc.strerror, exc.filename or tmp)
    err = comm.bcast(err, root=0)
    if err:                 # on every rank alike: a full disk ends the run, not rank 0 alone
        raise on_every_rank(OSError(*err))
    return path if rank == 0 else None


def _text_bytes(text: str) -> np.ndarray:
    return np.frombuffer(text.encode(), dtype=np.uint8)


def _load_all(path: str) -> tuple[dict, dict]:
    """Rank 0: every array of the file and its record, or CheckpointError."""
    plain_file(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path}: unreadable ({type(exc).__name__}: {exc}); "
                              "the file is damaged, truncated or is not a cellmig checkpoint") from None
    if "meta" not in arrays:
        raise CheckpointError(f"checkpoint {path}: no 'meta' record, so not a cellmig checkpoint "
                              f"(it holds {', '.join(sorted(arrays)[:6]) or 'nothing'})")
    text = str(arrays.pop("meta"))
    meta_sum = arrays.pop("meta_sum", None)
    if meta_sum is not None and (meta_sum.shape != (1,) or int(meta_sum[0]) != checksum(_text_bytes(text))):
        raise damaged(path, "meta (the record)")
    try:
        meta = json.loads(text)
        if not isinstance(meta, dict):
            raise ValueError("not an object")
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {path}: its 'meta' record is not valid JSON ({exc})") from None
    if "format" not in meta:          # version 1: written before the format had a name
        if not {"t", "step"} <= set(meta):
            raise CheckpointError(f"checkpoint {path}: its record has no time and step: not a cellmig checkpoint")
        meta = _upgrade_v1(meta, arrays)
    elif meta["format"] != FORMAT:
        raise CheckpointError(f"checkpoint {path}: format {meta['format']!r}, not {FORMAT!r}")
    elif int(meta.get("version", 0)) > VERSION:
        raise CheckpointError(f"checkpoint {path}: format version {meta['version']} is newer than this "
                              f"cellmig reads ({VERSION}); update cellmig")
    for key in ("t", "step"):
        if key not in meta:
            raise CheckpointError(f"checkpoint {path}: its record has no {key!r}")
    for name in meta.get("vectors", []):
        for f in meta.get("fields", []):
            for part in ("x", "v"):
                if f"vec:{name}:{f}:{part}" not in arrays:
                    raise CheckpointError(f"checkpoint {path}: vector {name!r} lacks field {f!r} (incomplete file)")
    for k in meta.get("cell_data", []):
        if f"cell:{k}:x" not in arrays or f"cell:{k}:v" not in arrays:
            raise CheckpointError(f"checkpoint {path}: internal variable {k!r} is listed but missing")
    meta["verified"] = _verify_arrays(path, meta, meta_sum is not None, arrays)
    return meta, arrays


def _verify_arrays(path: str, meta: dict, has_record_sum: bool, arrays: dict) -> bool:
    """Check every array against the record's checksums; False for a file written before
    checksums (nothing to check against)."""
    if int(meta.get("version", 0)) < CHECKED_FROM:
        return False
    sums = meta.get("checksums")
    if not has_record_sum or not isinstance(sums, dict):
        raise CheckpointError(f"checkpoint {path}: format version {meta['version']} but no checksums: "
                              "the file is damaged")
    for name in sorted(arrays):
        if sums.get(name) != as_hex(checksum(arrays[name])):
            raise damaged(path, name)
    return True


def _upgrade_v1(meta: dict, arrays: dict) -> dict:
    """The first format: <field>_x/_v for the solution, iv_<name>_x/_v; no integrator state."""
    fields = sorted({k[:-2] for k in arrays if k.endswith("_x") and not k.startswith("iv_")})
    cells = sorted({k[3:-2] for k in arrays if k.startswith("iv_") and k.endswith("_x")})
    for f in fields:
        arrays[f"vec:solution:{f}:x"], arrays[f"vec:solution:{f}:v"] = arrays.pop(f"{f}_x"), arrays.pop(f"{f}_v")
    for k in cells:
        arrays[f"cell:{k}:x"], arrays[f"cell:{k}:v"] = arrays.pop(f"iv_{k}_x"), arrays.pop(f"iv_{k}_v")
    return {**meta, "format": FORMAT, "version": 1, "vectors": ["solution"], "fields": fields, "cell_data": cells}


def inspect(path: str, comm) -> dict:
    """Collective: validate the file (everything that does not need the mesh) and return
    its record on every rank, or raise the same CheckpointError on every rank."""
    if _is_hdf5(path, comm):
        from . import checkpoint_h5
        return checkpoint_h5.inspect(path, comm)
    meta, err = None, None
    if comm.Get_rank() == 0:
        try:
            meta, _ = _load_all(path)
        except CheckpointError as exc:
            err = str(exc)
    meta, err = comm.bcast((meta, err), root=0)
    if err:
        raise CheckpointError(err)
    return meta


def read(path: str, comm, layout, centroids: np.ndarray, cell_shapes: dict[str, tuple]):
    """Collective: (record, {vector name: local array}, {internal variable: local cell array}).

    Local arrays hold every local dof (ghosts included; constrained dofs 0, the caller
    writes its boundary values). Raises CheckpointError on every rank for any mismatch."""
    if _is_hdf5(path, comm):
        from . import checkpoint_h5
        return checkpoint_h5.read(path, comm, layout, centroids, cell_shapes)
    from scipy.spatial import cKDTree
    rank = comm.Get_rank()
    meta, arrays, err = None, None, None
    if rank == 0:
        try:
            meta, arrays = _load_all(path)
            check_record(meta, path, layout, cell_shapes)
        except CheckpointError as exc:
            err, meta = str(exc), None
    meta, err = comm.bcast((meta, err), root=0)
    if err:
        raise CheckpointError(err)
    vectors = {}
    bad = None
    for name in meta["vectors"]:
        U = np.zeros(layout.nlocal)
        for f in layout.fields:
            xy = comm.bcast(arrays[f"vec:{name}:{f.name}:x"] if rank == 0 else None, root=0)
            v = comm.bcast(arrays[f"vec:{name}:{f.name}:v"] if rank == 0 else None, root=0)
            idx, X, _ = layout.field_slices_of_local(f.name)
            if len(X):
                dist, j = cKDTree(xy).query(X) if len(xy) else (np.full(len(X), np.inf), None)
                if dist.max() > 1e-6 * max(1.0, np.abs(X).max()) or v.shape[1:] != idx.shape[1:]:
                    bad = f"field {f.name}"
                else:
                    U[idx] = v[j]
        vectors[name] = U
    cells = {}
    for k, shape in cell_shapes.items():
        xy = comm.bcast(arrays[f"cell:{k}:x"] if rank == 0 else None, root=0)
        v = comm.bcast(arrays[f"cell:{k}:v"] if rank == 0 else None, root=0)
        if len(centroids):
            dist, j = cKDTree(xy).query(centroids) if len(xy) else (np.full(len(centroids), np.inf), None)
            if dist.max() > 1e-6 * max(1.0, np.abs(centroids).max()) or v.shape[1:] != tuple(shape[1:]):
                bad = bad or f"internal variable {k}"
                continue
            cells[k] = v[j]
        else:
            cells[k] = np.zeros((0,) + tuple(shape[1:]))
    bad = comm.allgather(bad)
    bad = next((b for b in bad if b), None)
    if bad:
        raise CheckpointError(f"checkpoint {path} does not match this mesh ({bad}: nodes or cells of the mesh "
                              "are not in the file, or the shapes differ)")
    return meta, vectors, cells
