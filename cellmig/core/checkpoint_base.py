"""What the two checkpoint containers share (checkpoint.py's `.npz`, checkpoint_h5.py's HDF5):
the format's name and version, its error, the dataset checksums, the room check before a
write and the record's check against a problem. A module of its own so that neither
container imports the other for it.
"""
from __future__ import annotations

import errno
import os
import stat

import numpy as np

FORMAT = "cellmig-checkpoint"
VERSION = 3
CHECKED_FROM = 3     # the first version (of the .npz; the HDF5 file's is one more) with checksums


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: truncated, foreign, or for another problem/mesh."""


# -- checksums -----------------------------------------------------------------------------------
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1, _MIX2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
_MOD = 1 << 64


def _mix(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser (in place, wrapping uint64 arithmetic): every input bit moves
    about half the output bits, so one flipped bit changes the sum below."""
    z ^= z >> np.uint64(30)
    z *= _MIX1
    z ^= z >> np.uint64(27)
    z *= _MIX2
    z ^= z >> np.uint64(31)
    return z


def checksum(values: np.ndarray, start: int = 0) -> int:
    """Σ_i mix(mix(start + i) ^ word_i) mod 2^64 over the 8-byte words of `values` (a float64
    array's bits), i its index in the whole dataset. A sum over global indices: the ranks'
    partial sums, each from its own `start`, add (mod 2^64) to the whole array's."""
    raw = np.ascontiguousarray(values).reshape(-1).view(np.uint8)
    if raw.size % 8:
        raw = np.concatenate([raw, np.zeros(8 - raw.size % 8, np.uint8)])
    words = raw.view(np.uint64)
    with np.errstate(over="ignore"):
        z = np.arange(start, start + len(words), dtype=np.uint64)
        z = _mix(z * _GOLDEN + _GOLDEN)
        z ^= words
        return int(_mix(z).sum(dtype=np.uint64))


def total_checksums(comm, partials: list[int]) -> list[int]:
    """The whole datasets' checksums from every rank's partial sums (one collective)."""
    rows = comm.allgather([int(p) for p in partials]) if comm.Get_size() > 1 else [partials]
    return [sum(col) % _MOD for col in zip(*rows)] if rows and rows[0] else []


def as_hex(value: int) -> str:
    return f"{int(value) % _MOD:016x}"


def on_every_rank(exc: OSError) -> OSError:
    """Mark an error raised alike on every rank (a decision rank 0 took and broadcast): the
    ranks can end together, no rank needs to abort the others."""
    exc.on_every_rank = True
    return exc


def no_room(path: str, need: int) -> OSError:
    return on_every_rank(OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (the checkpoint needs about "
                                               f"{need / 1e6:.3g} MB)", path))


def free_bytes(directory: str) -> int | None:
    """Bytes an unprivileged writer may still use on the file system of `directory`."""
    try:
        st = os.statvfs(directory)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def check_room(comm, path: str, need: int) -> None:
    """Collective: raise OSError(ENOSPC) on every rank if the file system of `path` lacks
    room for `need` bytes (rank 0 decides). A write that meets a full disk inside the HDF5
    library may crash the process, so the space is looked at before."""
    short = None
    if comm.Get_rank() == 0:
        free = free_bytes(os.path.dirname(path) or ".")
        short = free is not None and free < need
    if comm.bcast(short, root=0):
        raise no_room(path, need)


def plain_file(path: str) -> None:
    """Raise CheckpointError unless `path` is a regular file (a directory or a FIFO in its
    place is named as such, and never opened: a FIFO would block the reader)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path}: no such file") from None
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path}: cannot be read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise CheckpointError(f"checkpoint {path}: a directory, not a checkpoint file")
    if not stat.S_ISREG(st.st_mode):
        raise CheckpointError(f"checkpoint {path}: not a regular file")


def remove_quietly(path: str) -> None:
    """Remove a file this module wrote beside a checkpoint (a partial .tmp)."""
    try:
        os.remove(path)
    except OSError:
        pass


def damaged(path: str, dataset: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {path}: dataset {dataset} is damaged: its checksum does not match the one "
                           "written with it")


def check_record(meta: dict, path: str, layout, cell_shapes: dict) -> None:
    """A checkpoint of this model: the same fields and every internal variable it needs."""
    need = [f.name for f in layout.fields]
    if sorted(meta["fields"]) != sorted(need):
        raise CheckpointError(f"checkpoint {path}: written for fields {', '.join(meta['fields'])}, "
                              f"this problem has {', '.join(need)} (another model?)")
    missing = sorted(set(cell_shapes) - set(meta["cell_data"]))
    if missing:
        raise CheckpointError(f"checkpoint {path}: no internal variable {', '.join(missing)} "
                              "(written for another material?)")
