"""A sweep's points keep to folders of their own, and a signal stops the whole sweep:
no point starts after it, the running points end `interrupted`
with their checkpoints, no worker outlives the sweep, summary.csv says what became of
every point, and the exit status is 128 + the signal's number."""
import csv
import glob
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ENV, PAPER, ROOT, run_cellmig, whole_machine

STATES = {"completed", "interrupted", "failed", "not run"}
XI = "model.traction.xi=1 Pa,2 Pa,3 Pa,4 Pa,5 Pa,6 Pa"
# runs of a few seconds each (they are stopped long before their end), few outputs
LONG = ["--set", "time.end=4 h", "--set", "time.dt=5 s", "--set", "output.fields=false",
        "--set", "output.figures=false"]


def _rows(p):
    with open(p, newline="") as fh:
        return list(csv.DictReader(fh))


def test_values_alike_as_folder_names_get_folders_of_their_own(tmp_path):
    """`2*3 h` and `2/3 h` both slug to `2_3_h`: each point still gets its own folder, its
    own row, and the same folder at the next invocation (which then skips both)."""
    base = tmp_path / "S"
    args = ["sweep", PAPER, "-o", base, "-j", "2", "--set", "output.fields=false", "--set", "output.figures=false",
            "--param", "time.end=2*3 h,2/3 h"]
    run_cellmig(*args, check=True)
    rows = _rows(base / "summary.csv")
    assert [r["time.end"] for r in rows] == ["2*3 h", "2/3 h"]
    assert len({r["point"] for r in rows}) == 2, rows
    for r, t in zip(rows, (21600.0, 2400.0)):
        assert r["status"] == "completed" and float(r["t"]) == t
        info = json.loads((base / r["point"] / "run.json").read_text())
        assert info["status"] == "completed" and info["t"] == t      # the row's folder holds the row's run
    assert sorted(p.name for p in base.iterdir() if p.is_dir()) == sorted(r["point"] for r in rows)
    again = run_cellmig(*args, check=True)
    assert again.stdout.count("completed earlier with the same config and versions, skipped") == 2, again.stdout


def test_two_values_that_are_one_point_are_refused(tmp_path):
    r = run_cellmig("sweep", PAPER, "-o", tmp_path / "S", "--param", "time.end=2 h,120 min")
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "'2 h' and '120 min' are the same point" in lines[0]
    assert not (tmp_path / "S" / "summary.csv").exists()


def _session(sid):
    """The pids of the processes in session `sid` (the sweep's, whatever their parent now)."""
    out = subprocess.run(["ps", "-eo", "pid=,sid="], capture_output=True, text=True).stdout.split()
    return {int(p) for p, s in zip(out[::2], out[1::2]) if int(s) == sid}


def _interrupted_sweep(tmp_path, send, extra=(), mpi=0):
    with whole_machine(mpi or 1):
        return _interrupt_sweep(tmp_path, send, extra, mpi)


def _interrupt_sweep(tmp_path, send, extra, mpi):
    """Start a 6-point sweep in a session of its own, `send(proc)` once a point's run is
    under way, and wait for it to end: (returncode, stdout, stderr, folder, processes that
    outlived it by 10 s). Whatever is left is killed by pid at the end."""
    base = tmp_path / "S"
    cmd = [sys.executable, "-m", "cellmig", "sweep", PAPER, "-o", str(base), *LONG, "--param", XI, *extra]
    if mpi:
        cmd = ["mpiexec", "-n", str(mpi), sys.executable, "-m", "mpi4py.futures"] + cmd[1:]
    out, err = open(tmp_path / "out.txt", "w+"), open(tmp_path / "err.txt", "w+")
    p = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=ENV, cwd=ROOT, start_new_session=True)
    left = set()
    try:
        t0 = time.time()
        while not glob.glob(str(base / "*" / "history.csv")):
            assert p.poll() is None and time.time() - t0 < 120, "the sweep ended before any point ran"
            time.sleep(0.02)
        send(p)
        try:
            code = p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            code = "still running 60 s after the signal"
        t1 = time.time()
        while _session(p.pid) and time.time() - t1 < 10:
            time.sleep(0.1)
        left = _session(p.pid)
        out.seek(0), err.seek(0)
        return code, out.read(), err.read(), base, left
    finally:
        for pid in _session(p.pid) | ({p.pid} if p.poll() is None else set()):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def _check_states(base, signame):
    """summary.csv: a row per point, each in its true state; some interrupted, some never
    started; an interrupted point has its checkpoint, one not run has no run of this sweep."""
    rows = _rows(base / "summary.csv")
    assert [r["model.traction.xi"] for r in rows] == [f"{i} Pa" for i in range(1, 7)]
    states = [r["status"] for r in rows]
    assert set(states) <= STATES, states
    assert "interrupted" in states and "not run" in states, states
    for r in rows:
        d = base / r["point"]
        if r["status"] == "interrupted" and r["reason"] == f"{signame} before its run started":
            assert not glob.glob(str(d / "checkpoints" / "*"))     # stopped in its set-up: nothing to keep
        elif r["status"] == "interrupted":
            info = json.loads((d / "run.json").read_text())
            assert info["status"] == "interrupted" and signame in info["reason"], info["reason"]
            assert glob.glob(str(d / "checkpoints" / "*")), f"{d}: no checkpoint"
        elif r["status"] == "not run":
            assert not (d / "run.json").exists(), f"{d}: a point marked not run ran"
    return rows


def _check_end(code, stdout, stderr, base, left, signum):
    name = signal.Signals(signum).name
    assert code == 128 + signum, (code, stdout, stderr)
    assert not left, f"processes of the sweep still there 10 s after it ended: {left}"
    last = (stderr.strip().splitlines() or [""])[-1]
    assert f"interrupted by {name}" in last and str(base / "summary.csv") in last, stderr
    rows = _check_states(base, name)
    time.sleep(1)                   # nothing runs on after the sweep ended
    assert _rows(base / "summary.csv") == rows
    assert not [r for r in rows if r["status"] == "not run" and (base / r["point"] / "run.json").exists()]


def test_sigterm_to_a_j2_sweep_stops_it_whole(tmp_path):
    res = _interrupted_sweep(tmp_path, lambda p: p.send_signal(signal.SIGTERM), ("-j", "2"))
    _check_end(*res, signal.SIGTERM)


def test_ctrl_c_to_the_process_group_of_a_j2_sweep_stops_it_whole(tmp_path):
    res = _interrupted_sweep(tmp_path, lambda p: os.killpg(p.pid, signal.SIGINT), ("-j", "2"))
    _check_end(*res, signal.SIGINT)


def test_sigint_to_the_parent_alone_of_a_j2_sweep_stops_it_whole(tmp_path):
    res = _interrupted_sweep(tmp_path, lambda p: p.send_signal(signal.SIGINT), ("-j", "2"))
    _check_end(*res, signal.SIGINT)


def test_sigterm_to_a_serial_sweep_stops_it_whole(tmp_path):
    res = _interrupted_sweep(tmp_path, lambda p: p.send_signal(signal.SIGTERM))
    _check_end(*res, signal.SIGTERM)


def test_sigterm_to_mpiexec_of_an_mpi4py_futures_sweep_stops_it_whole(tmp_path):
    """mpiexec hands the signal to every process (OpenMPI: SIGTERM); the sweep's first
    process writes the summary; its non-zero exit is MPI_Abort's, so mpiexec's status is 1."""
    code, stdout, stderr, base, left = _interrupted_sweep(tmp_path, lambda p: p.send_signal(signal.SIGTERM), mpi=3)
    assert code != 0 and not left, (code, left, stderr)
    assert "interrupted by SIGTERM" in stderr and str(base / "summary.csv") in stderr, stderr
    _check_states(base, "SIGTERM")


# a one-point sweep of a few seconds
QUICK = ["--set", "time.end=10 min", "--set", "domain.cells=20", "--set", "output.fields=false",
         "--set", "output.figures=false", "--param", "model.traction.xi=2 Pa"]


def _files(d):
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file() and p.name != ".cellmig.lock"}


def test_a_sweep_of_another_config_of_the_same_name_does_not_replace_its_points(tmp_path):
    """The issue's a/scene.yaml and b/scene.yaml (E changed): both default to runs/scene-sweep.
    b's sweep goes to runs/scene-sweep-2 and says so, and is refused with -o runs/scene-sweep
    without --force; a's completed point stays as it was; a's own sweep, even changed, still
    reruns its changed point in its folder."""
    text = open(PAPER).read()
    assert "E: 20 kPa" in text
    for sub, t in (("a", text), ("b", text.replace("E: 20 kPa", "E: 30 kPa"))):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "scene.yaml").write_text(t)
    sweep = lambda cfg, *extra: run_cellmig("sweep", cfg, *QUICK, *extra, cwd=tmp_path)
    run_cellmig("sweep", "a/scene.yaml", *QUICK, cwd=tmp_path, check=True)
    a_dir = tmp_path / "runs" / "scene-sweep"
    a_files = _files(a_dir / "xi=2_Pa")
    assert json.loads(a_files["run.json"])["status"] == "completed"
    r = sweep("b/scene.yaml")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "runs/scene-sweep holds a sweep of a/scene.yaml; writing runs/scene-sweep-2" in r.stdout, r.stdout
    b_info = json.loads((tmp_path / "runs" / "scene-sweep-2" / "xi=2_Pa" / "run.json").read_text())
    assert b_info["status"] == "completed" and b_info["config"] == str(tmp_path / "b" / "scene.yaml")
    assert _files(a_dir / "xi=2_Pa") == a_files
    r = sweep("b/scene.yaml", "-o", "runs/scene-sweep")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stdout + r.stderr
    assert lines[0].startswith("error: runs/scene-sweep holds a sweep of a/scene.yaml, not of b/scene.yaml"), lines
    assert _files(a_dir / "xi=2_Pa") == a_files
    # a's own sweep: its folder, its point skipped; a changed a/scene.yaml reruns it there
    r = sweep("a/scene.yaml")
    assert r.returncode == 0 and "skipped" in r.stdout and "writing" not in r.stdout, r.stdout + r.stderr
    (tmp_path / "a" / "scene.yaml").write_text(text.replace("E: 20 kPa", "E: 25 kPa"))
    r = sweep("a/scene.yaml")
    assert r.returncode == 0 and "xi=2_Pa: rerun: the config changed" in r.stdout, r.stdout + r.stderr
    assert f"summary: {a_dir / 'summary.csv'}" in r.stdout
    # with --force, b's sweep goes into a's folder, saying what it does
    r = sweep("b/scene.yaml", "-o", "runs/scene-sweep", "--force")
    assert r.returncode == 0 and "sweeping b/scene.yaml into the sweep of a/scene.yaml (--force)" in r.stdout, r.stdout


def test_a_point_folder_that_is_a_symbolic_link_is_refused(tmp_path):
    """A point's folder that links to a completed run elsewhere: the sweep that would rerun
    the point is refused, with or without --force, and the run the link points to is intact."""
    base = tmp_path / "S"
    run_cellmig("sweep", PAPER, "-o", base, *QUICK, check=True)
    precious = tmp_path / "precious"
    (base / "xi=2_Pa").rename(precious)
    (base / "xi=2_Pa").symlink_to(precious)
    kept = _files(precious)
    for extra in ([], ["--force"]):
        r = run_cellmig("sweep", PAPER, "-o", base, "--set", "time.end=20 min", *QUICK[2:], *extra)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stdout + r.stderr
        assert lines[0] == (f"error: {base}/xi=2_Pa is a symbolic link (to {precious}): a sweep writes a point only "
                            "into a folder of its own, never through a link; move the link away, or choose another -o")
        assert _files(precious) == kept
        assert (base / "xi=2_Pa").is_symlink()
