"""Checkpoints that cannot be lost or silently wrong: a full disk at a checkpoint, many
checkpointing processes at once, damaged files.

A checkpoint's datasets each carry a checksum (a sum over the global element indices, so a
file written on 2 ranks is checked on 1 or 3); a damaged file is one line naming the file and
the dataset, exit 2, on every rank. A full disk is seen before the HDF5 library meets it (it
may crash inside C on ENOSPC): exit 1, the previous checkpoint intact, no partial file.
"""
import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from conftest import PAPER, ROOT, run_cellmig

QUICK = ["--set", "output.figures=false", "--set", "output.every=1000", "-q"]
NOISE = ("Traceback", "HDF5-DIAG", "PETSC ERROR", "mca_sharedfp", "H5Fcreate", "H5Fopen", "MPI_File_open")


def _clean(stderr):
    bad = [n for n in NOISE if n in stderr]
    assert not bad, (bad, stderr[-3000:])


def _errors(stderr):
    """The lines cellmig printed (mpiexec adds its own banner after a non-zero exit)."""
    return [ln for ln in stderr.splitlines() if ln.startswith(("error:", "warning:", "cellmig:"))]


# -- a full disk at an HDF5 checkpoint ----------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    yield mnt
    subprocess.run(["umount", str(mnt)], capture_output=True)


def _fill(mnt, leave_kb):
    """Fill the tmpfs with a file of the test's own, leaving `leave_kb` kB: room for the run's
    other files (history rows, run.json beside) but not for a checkpoint (25 kB here)."""
    st = os.statvfs(mnt)
    free = st.f_bavail * st.f_frsize
    with open(mnt / "filler", "wb") as fh:
        fh.write(b"\0" * max(free - leave_kb * 1024, 0))


@pytest.mark.parametrize("ranks", [1, 2])
def test_full_disk_at_a_checkpoint_stops_cleanly_with_the_previous_one_intact(small_disk, ranks):
    run = small_disk / "run"
    run_cellmig("run", PAPER, "-o", run, *QUICK, "--set", "time.end=20 min", "--set", "output.checkpoint_every=1",
                ranks=ranks, check=True)
    ck = run / "checkpoints" / "last.h5"
    before = ck.read_bytes()
    _fill(small_disk, 16)
    r = run_cellmig("restart", run, "--until", "40 min", "-q", ranks=ranks)
    assert r.returncode == 1, (r.returncode, r.stderr[-3000:])
    _clean(r.stderr)
    errs = [ln for ln in _errors(r.stderr) if ln.startswith("error:")]
    assert len(errs) == 1 and "No space left on device" in errs[0] and "last.h5" in errs[0], r.stderr
    assert sorted(os.listdir(run / "checkpoints")) == ["last.h5"]         # no .tmp left
    assert ck.read_bytes() == before
    # with room again, the run continues from the checkpoint that was kept
    os.remove(small_disk / "filler")
    r = run_cellmig("restart", run, "--until", "40 min", "-q", ranks=ranks, check=True)
    _clean(r.stderr)
    assert json.load(open(run / "run.json"))["status"] == "completed"


def test_a_full_disk_met_inside_the_hdf5_write_also_ends_cleanly(small_disk):
    """The room is checked before writing; should the disk fill during the write (another
    process), the failed write ends the run alike: the space check is switched off here."""
    run = small_disk / "run"
    run_cellmig("run", PAPER, "-o", run, *QUICK, "--set", "time.end=20 min", "--set", "output.checkpoint_every=1",
                check=True)
    before = (run / "checkpoints" / "last.h5").read_bytes()
    _fill(small_disk, 16)
    code = ("import sys; from cellmig.core import checkpoint_h5; checkpoint_h5.check_room = lambda *a: None; "
            "from cellmig.cli import main; sys.argv[1:] = ['restart', sys.argv[1], '--until', '40 min', '-q']; main()")
    r = subprocess.run([sys.executable, "-c", code, str(run)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 1, (r.returncode, r.stderr[-3000:])
    _clean(r.stderr)
    assert "No space left on device" in r.stderr and "files written before are intact" in r.stderr
    assert sorted(os.listdir(run / "checkpoints")) == ["last.h5"]
    assert (run / "checkpoints" / "last.h5").read_bytes() == before


# -- many checkpointing processes at once ------------------------------------------------
def test_many_concurrent_checkpointing_runs_do_not_disturb_each_other(tmp_path):
    """One-process runs started alone are isolated MPI singletons, which share one session
    directory: OMPIO's shared-file-pointer component put a file there at every checkpoint.
    Eight runs of different lengths (so some end while others checkpoint) at every step."""
    def run(i):
        return run_cellmig("run", PAPER, "-o", tmp_path / f"r{i}", *QUICK, "--set", f"time.end={8 * (i + 1)} min",
                           "--set", "output.checkpoint_every=1")

    def restart(i):
        return run_cellmig("restart", tmp_path / f"r{i}", "--until", f"{8 * (i + 1) + 6} min", "-q")
    for step in (run, restart):
        with ThreadPoolExecutor(8) as pool:
            results = list(pool.map(step, range(8)))
        for i, r in enumerate(results):
            assert r.returncode == 0, (step.__name__, i, r.stderr[-3000:])
            _clean(r.stderr)
    for i in range(8):
        assert json.load(open(tmp_path / f"r{i}" / "run.json"))["status"] == "completed"


# -- damaged checkpoints ----------------------------------------------------------------
def _dataset(path, group, name):
    """A dataset of an HDF5 checkpoint, read with PETSc as cellmig writes it."""
    from petsc4py import PETSc
    w = PETSc.ViewerHDF5().create(str(path), "r", comm=PETSc.COMM_SELF)
    v = PETSc.Vec().create(comm=PETSc.COMM_SELF)
    v.setName(name)
    w.pushGroup(group)
    v.load(w)
    w.popGroup()
    out = v.getArray().copy()
    v.destroy()
    w.destroy()
    return out


def _flip_in_u(path):
    """Flip the lowest byte of one u value in the file: a change of 1e-13 relative, which a
    restart without checksums continues from without a word."""
    vals = _dataset(path, "/vec/solution/u", "v")
    blob = bytearray(path.read_bytes())
    key = vals[40:44].tobytes()
    at = blob.find(key)
    assert at > 0 and blob.find(key, at + 1) < 0
    blob[at] ^= 0x01
    path.write_bytes(bytes(blob))


def _flip_first(path):
    blob = bytearray(path.read_bytes())
    blob[0] ^= 0xFF
    path.write_bytes(bytes(blob))


def _directory(path):
    os.remove(path)
    os.mkdir(path)


@pytest.fixture(scope="module")
def good_runs(tmp_path_factory):
    """A 10-minute run's folder with its checkpoint, written on 1 rank and on 2."""
    base = tmp_path_factory.mktemp("good")
    for ranks in (1, 2):
        run_cellmig("run", PAPER, "-o", base / f"n{ranks}", *QUICK, "--set", "time.end=10 min", ranks=ranks, check=True)
    return base


def _copy(good_runs, tmp_path, ranks=1):
    d = tmp_path / "run"
    shutil.copytree(good_runs / f"n{ranks}", d)
    return d, d / "checkpoints" / "last.h5"


@pytest.mark.parametrize("damage, says", [
    (_directory, "a directory, not a checkpoint file"),
    (_flip_first, "not HDF5's signature"),
    (_flip_in_u, "dataset /vec/solution/u/v is damaged"),
], ids=["directory", "first_byte", "u_data"])
def test_a_damaged_checkpoint_is_one_line_naming_file_and_dataset(good_runs, tmp_path, damage, says):
    d, ck = _copy(good_runs, tmp_path)
    damage(ck)
    r = run_cellmig("restart", d, "--until", "20 min", "-q")
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and r.stderr.startswith(f"error: checkpoint {ck}: ")
    assert says in r.stderr, r.stderr
    _clean(r.stderr)


@pytest.mark.parametrize("written, read", [(2, 3), (2, 1)], ids=["2to3", "2to1"])
def test_checksums_do_not_depend_on_the_number_of_ranks(good_runs, tmp_path, written, read):
    """A checkpoint written on n ranks is verified on m: the intact file restarts, one flipped
    byte in u is the same one-line error on every rank."""
    d, ck = _copy(good_runs, tmp_path, written)
    intact = tmp_path / "intact"
    shutil.copytree(d, intact)
    r = run_cellmig("restart", intact, "--until", "15 min", "-q", ranks=read, check=True)
    _clean(r.stderr)
    assert not _errors(r.stderr), r.stderr
    _flip_in_u(ck)
    r = run_cellmig("restart", d, "--until", "15 min", "-q", ranks=read)
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    _clean(r.stderr)
    assert _errors(r.stderr) == [f"error: checkpoint {ck}: dataset /vec/solution/u/v is damaged: its checksum does "
                                 "not match the one written with it"], r.stderr


def test_the_checksum_is_a_sum_over_global_indices():
    """Any split of an array into consecutive parts, each summed from its own start, adds up
    to the whole array's checksum; one flipped bit, or two values swapped, change it."""
    from cellmig.core.checkpoint import checksum
    rng = np.random.default_rng(3)
    a = rng.standard_normal(1001)
    whole = checksum(a)
    for cuts in ([0, 1001], [0, 1, 500, 1001], [0, 333, 334, 900, 1001]):
        parts = sum(checksum(a[i:j], i) for i, j in zip(cuts[:-1], cuts[1:])) % 2**64
        assert parts == whole
    b = a.copy()
    b.view(np.uint64)[17] ^= np.uint64(1)
    assert checksum(b) != whole
    c = a.copy()
    c[[3, 4]] = c[[4, 3]]
    assert checksum(c) != whole


def _rewrite_h5(src, dst, edit):
    """Copy a cellmig HDF5 checkpoint dataset by dataset with its record changed by `edit`
    and no record checksum: a file as an older cellmig wrote it."""
    from petsc4py import PETSc
    meta = json.loads(_dataset(src, "/meta", "json").astype(np.uint8).tobytes().decode())
    names = [(f"/vec/{v}/{f}", p) for v in meta["vectors"] for f in meta["fields"] for p in "xv"]
    names += [(f"/cell/{k}", p) for k in meta["cell_data"] for p in "xv"]
    w = PETSc.ViewerHDF5().create(str(dst), "w", comm=PETSc.COMM_SELF)
    r = PETSc.ViewerHDF5().create(str(src), "r", comm=PETSc.COMM_SELF)
    for g, n in names:
        v = PETSc.Vec().create(comm=PETSc.COMM_SELF)
        v.setName(n)
        r.pushGroup(g)
        v.load(r)
        r.popGroup()
        w.pushGroup(g)
        v.view(w)
        w.popGroup()
        v.destroy()
    r.destroy()
    edit(meta)
    m = PETSc.Vec().createWithArray(np.frombuffer(json.dumps(meta).encode(), np.uint8).astype(float),
                                    comm=PETSc.COMM_SELF)
    m.setName("json")
    w.pushGroup("/meta")
    m.view(w)
    w.popGroup()
    m.destroy()
    w.destroy()


def test_a_checkpoint_written_before_checksums_restarts_with_a_warning(good_runs, tmp_path):
    d, ck = _copy(good_runs, tmp_path)
    old = tmp_path / "old.h5"

    def as_before(meta):
        meta["version"] = 3
        meta.pop("checksums", None)
    _rewrite_h5(ck, old, as_before)
    shutil.copy(old, ck)
    r = run_cellmig("restart", d, "--until", "15 min", "-q", check=True)
    assert _errors(r.stderr) == [f"warning: checkpoint {ck}: written without checksums (by an older cellmig), so "
                                 "its data cannot be verified"], r.stderr
    # a file that says it has checksums but lost them is damaged, not old
    _rewrite_h5(ck, old, lambda meta: meta.update(version=4))
    shutil.copytree(good_runs / "n1", tmp_path / "lost")
    shutil.copy(old, tmp_path / "lost" / "checkpoints" / "last.h5")
    r = run_cellmig("restart", tmp_path / "lost", "--until", "15 min", "-q")
    assert r.returncode == 2 and "no checksums: the file is damaged" in r.stderr, r.stderr


def test_the_npz_fallback_checks_its_checksums_too(tmp_path, monkeypatch):
    """Where PETSc has no HDF5: a changed array in an otherwise valid .npz (the zip's own
    CRC rewritten with it) is named; an .npz from before checksums reads with verified False."""
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.core import checkpoint, checkpoint_h5
    from cellmig.model.simulation import Simulation
    monkeypatch.setattr(checkpoint_h5, "available", lambda: False)
    cfg, _ = load_config(PAPER, ["time.end=5 min", "output.figures=false"])
    sim = Simulation(cfg, str(tmp_path / "run"))
    sim.run()
    path = sim.checkpoint()
    sim.destroy()
    assert path.endswith("last.npz")
    assert checkpoint.inspect(path, MPI.COMM_WORLD)["verified"] is True
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["vec:solution:u:v"] = arrays["vec:solution:u:v"].copy()
    arrays["vec:solution:u:v"].view(np.uint64)[5] ^= np.uint64(1)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(checkpoint.CheckpointError, match=r"bad.npz: dataset vec:solution:u:v is damaged"):
        checkpoint.inspect(str(tmp_path / "bad.npz"), MPI.COMM_WORLD)
    meta = json.loads(str(arrays.pop("meta")))
    arrays.pop("meta_sum")
    meta["version"] = 2
    meta.pop("checksums")
    np.savez(tmp_path / "old.npz", meta=json.dumps(meta), **arrays)
    assert checkpoint.inspect(str(tmp_path / "old.npz"), MPI.COMM_WORLD)["verified"] is False
