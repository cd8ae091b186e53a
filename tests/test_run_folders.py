"""Run, sweep and fit folders: nothing cellmig did not write is
removed, a finished run is not replaced unasked, two processes never share a folder, a fit
leaves a record of itself however it ends, and the messages about killed segments and
vanished folders say what happened.

Short runs of the paper's strip (1 h, or a long span killed after its first steps).
"""
import json
import os
import shutil
import signal
import subprocess
import time

import pytest
from conftest import CELLMIG, ENV, PAPER, ROOT, run_cellmig, whole_machine

SHORT = ["-q", "--set", "time.end=1 h"]
# a run that is still going when the test acts on it (ended by the test)
LONG = ["-q", "--set", "time.end=200 h", "--set", "output.checkpoint_every=5"]


def _start(*args, **kw):
    return subprocess.Popen(CELLMIG + [str(a) for a in args], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _wait_for(pred, seconds=60.0):
    deadline = time.time() + seconds
    while time.time() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _status(d):
    try:
        return json.load(open(os.path.join(d, "run.json"))).get("status")
    except (OSError, ValueError):
        return None


def _running_with_checkpoint(d):
    return lambda: _status(d) == "running" and os.path.exists(os.path.join(d, "checkpoints", "last.h5")) \
        and os.path.exists(os.path.join(d, "history.csv"))


def _end(p, sig=signal.SIGTERM):
    if p.poll() is None:
        p.send_signal(sig)
    try:
        return p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()


def _user_files(d):
    """A project folder's own files, some where cellmig writes (fields/, checkpoints/)."""
    files = {"fields/microscopy_001.tif": "tif", "checkpoints/epoch10.pt": "pt", "fig/thesis.tex": "tex",
             "thesis.tex": "top", "notes.txt": "n"}
    for rel, text in files.items():
        os.makedirs(os.path.dirname(os.path.join(d, rel)) or d, exist_ok=True)
        with open(os.path.join(d, rel), "w") as fh:
            fh.write(text)
    return files


def _intact(d, files):
    for rel, text in files.items():
        assert open(os.path.join(d, rel)).read() == text, rel


def test_a_folder_of_other_files_is_refused_and_force_writes_beside_them(tmp_path):
    """A user's myproj/fields/microscopy_001.tif and myproj/checkpoints/epoch10.pt are still
    there after `cellmig run base.yaml -o myproj`."""
    d = tmp_path / "myproj"
    files = _user_files(d)
    r = run_cellmig("run", PAPER, "-o", d, *SHORT)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"{d} holds files cellmig did not write (e.g. " in lines[0] and "--force" in lines[0], lines[0]
    assert not (d / "run.json").exists() and not (d / ".cellmig.lock").exists()   # nothing written
    _intact(d, files)
    r = run_cellmig("run", PAPER, "-o", d, "--force", *SHORT)
    assert r.returncode == 0, r.stdout + r.stderr
    _intact(d, files)
    info = json.load(open(d / "run.json"))
    assert info["status"] == "completed"
    assert "fields/microscopy_001.tif" not in info["written"] and "notes.txt" not in info["written"]
    assert "history.csv" in info["written"] and any(w.startswith("fields/fields_") for w in info["written"])


@pytest.mark.parametrize("record", ["manifest", "older cellmig"])
def test_replacing_a_run_removes_only_what_it_wrote(tmp_path, record):
    """--force over a completed run: its own files go (a stale field of step 5 too), the
    user's files beside it stay, also those in fields/ and checkpoints/ and a name its
    run.json lists under `figures` (fig/thesis.tex was deleted). A folder of an older cellmig
    (no `written`): only cellmig's fixed names count as its."""
    d = tmp_path / "run"
    run_cellmig("run", PAPER, "-o", d, *SHORT, "--set", "output.every=5", check=True)
    assert (d / "fields" / "fields_000005.vtu").exists()
    info = json.load(open(d / "run.json"))
    info["figures"] = info.get("figures", []) + ["fig/thesis.tex", "thesis.tex"]
    if record == "older cellmig":
        del info["written"]
    json.dump(info, open(d / "run.json", "w"))
    files = _user_files(d)
    r = run_cellmig("run", PAPER, "-o", d, "--force", *SHORT, "--set", "output.every=40")
    assert r.returncode == 0, r.stdout + r.stderr
    _intact(d, files)
    assert not (d / "fields" / "fields_000005.vtu").exists()          # the earlier run's, replaced
    assert (d / "fields" / "fields_000040.vtu").exists()
    assert json.load(open(d / "run.json"))["status"] == "completed"
    assert "replacing the completed run in" in (d / "run.log").read_text()


def test_default_folders_of_two_configs_of_one_name_do_not_overwrite_each_other(tmp_path):
    """a/scene.yaml and b/scene.yaml run without -o get folders of their own (runs/scene, runs/scene-2)."""
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(PAPER, tmp_path / sub / "scene.yaml")
    ra = run_cellmig("run", "a/scene.yaml", *SHORT, cwd=tmp_path)
    rb = run_cellmig("run", "b/scene.yaml", *SHORT, cwd=tmp_path)
    assert ra.returncode == 0 and rb.returncode == 0, ra.stderr + rb.stderr
    assert "runs/scene holds a completed run of a/scene.yaml; writing runs/scene-2" in rb.stdout, rb.stdout
    a, b = (json.load(open(tmp_path / "runs" / n / "run.json")) for n in ("scene", "scene-2"))
    assert a["config"] == str(tmp_path / "a" / "scene.yaml") and b["config"] == str(tmp_path / "b" / "scene.yaml")
    # the same config again: its completed run is kept, the next number is taken
    r = run_cellmig("run", "a/scene.yaml", *SHORT, cwd=tmp_path)
    assert r.returncode == 0 and "writing runs/scene-3" in r.stdout, r.stdout


def test_a_completed_run_is_not_replaced_without_force_a_failed_one_is(tmp_path):
    """A completed run is not replaced by another run unless --force says so."""
    d = tmp_path / "run"
    run_cellmig("run", PAPER, "-o", d, *SHORT, check=True)
    before = (d / "run.json").read_text()
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, "--set", "model.material.mu=5 kPa")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"{d} holds a completed run of configs/homogeneous_paper_scheme.yaml" in r.stderr
    assert "--force" in r.stderr
    assert (d / "run.json").read_text() == before
    # a failed run is replaced without --force, and the log says so
    f = tmp_path / "failed"
    fail = ["--set", "time.dt_min=60 s", "--set", "solver.snes_rtol=1e-14", "--set", "solver.snes_atol=1e-30",
            "--set", "solver.snes_max_it=1"]
    assert run_cellmig("run", PAPER, "-o", f, *SHORT, *fail).returncode == 1
    assert _status(f) == "failed"
    r = run_cellmig("run", PAPER, "-o", f, *SHORT)
    assert r.returncode == 0, r.stderr
    assert _status(f) == "completed" and "replacing the failed run in" in (f / "run.log").read_text()


def test_an_interrupted_run_is_refused_and_points_to_restart(tmp_path):
    d = tmp_path / "run"
    p = _start("run", PAPER, "-o", d, *LONG)
    assert _wait_for(_running_with_checkpoint(d))
    _end(p)
    assert _status(d) == "interrupted"
    r = run_cellmig("run", PAPER, "-o", d, *SHORT)
    assert r.returncode == 2 and "holds an interrupted run" in r.stderr and f"cellmig restart {d}" in r.stderr


def test_a_second_run_into_a_folder_in_use_is_refused_and_a_killed_holder_blocks_nothing(tmp_path):
    """A second run into a folder a running one holds ends at once with one line naming the
    holder, leaves the holder's files alone; a killed holder blocks nothing."""
    d = tmp_path / "run"
    a = _start("run", PAPER, "-o", d, *LONG)
    try:
        assert _wait_for(_running_with_checkpoint(d))
        # waiting for the holder (a 200 h run) would hang: the timeout fails the test then
        r = run_cellmig("run", PAPER, "-o", d, *SHORT, "--set", "model.traction.f_ref=0.3 kPa", timeout=60)
        assert r.returncode == 2, r.stdout + r.stderr
        line = r.stderr.strip()
        assert len(line.splitlines()) == 1 and f"{d} is in use by pid {a.pid} on " in line, line
        assert "(`cellmig run " in line and "since" in line
        rr = run_cellmig("restart", d, "-q")
        assert rr.returncode == 2 and f"pid {a.pid}" in rr.stderr, rr.stderr
        cfg = (d / "config.resolved.yaml").read_text()
        assert "f_ref: 0.25 kPa" in cfg and "200 h" in json.dumps(json.load(open(d / "run.json"))["command"])
    finally:
        _end(a, signal.SIGKILL)
    # the kernel let go of the killed holder's lock: the folder is free, and says what it holds
    assert _status(d) == "running"
    r = run_cellmig("run", PAPER, "-o", d, *SHORT)
    assert r.returncode == 2 and "ended without a word" in r.stderr and "in use" not in r.stderr, r.stderr
    r = run_cellmig("run", PAPER, "-o", d, "--force", *SHORT)
    assert r.returncode == 0 and _status(d) == "completed", r.stderr


def test_on_two_ranks_a_folder_in_use_is_refused_with_one_line(tmp_path):
    """Rank 0 takes the lock and every rank learns the outcome: one line, exit 2, no hang."""
    d = tmp_path / "run"
    a = _start("run", PAPER, "-o", d, *LONG)
    try:
        assert _wait_for(_running_with_checkpoint(d))
        r = run_cellmig("run", PAPER, "-o", d, *SHORT, ranks=2, timeout=120)
        assert r.returncode == 2, r.stdout + r.stderr
        err = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
        assert len(err) == 1 and f"is in use by pid {a.pid}" in err[0], r.stderr
    finally:
        _end(a)
    # and a 2-rank run holds the folder against a one-rank one
    with whole_machine(2):
        b = subprocess.Popen(["mpiexec", "-n", "2"] + CELLMIG + ["run", PAPER, "-o", str(tmp_path / "two"), *LONG],
                             cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert _wait_for(_running_with_checkpoint(str(tmp_path / "two")), 120)
            r = run_cellmig("run", PAPER, "-o", tmp_path / "two", *SHORT)
            assert r.returncode == 2 and "is in use by pid" in r.stderr, r.stderr
        finally:
            _end(b)


def test_a_restart_after_a_sigkill_marks_the_killed_segment(tmp_path):
    """After a SIGKILLed segment and a successful restart, run.json marks that segment killed, not running."""
    d = tmp_path / "run"
    p = _start("run", PAPER, "-o", d, *LONG)
    assert _wait_for(_running_with_checkpoint(d))
    time.sleep(0.3)
    _end(p, signal.SIGKILL)
    t_last = float((d / "history.csv").read_text().strip().splitlines()[-1].split(",")[1])
    r = run_cellmig("restart", d, "--until", f"{t_last + 600:.0f} s", "-q")
    assert r.returncode == 0, r.stdout + r.stderr
    info = json.load(open(d / "run.json"))
    first, last = info["segments"][0], info["segments"][-1]
    assert first["status"] == "killed" and "SIGKILL" in first["reason"], first
    assert last["status"] == "completed" and info["status"] == "completed"


def test_a_folder_removed_mid_run_is_not_called_intact(tmp_path):
    """A folder deleted mid-run is reported as gone, not as "files written before are intact"."""
    d = tmp_path / "run"
    p = _start("run", PAPER, "-o", d, "-q", "--set", "time.end=50 h", "--set", "output.every=1")
    assert _wait_for(lambda: (d / "history.csv").exists())
    os.rename(d, tmp_path / "gone")       # gone from where the run writes, at once
    shutil.rmtree(tmp_path / "gone", ignore_errors=True)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 1, out + err
    assert f"the run folder {d} was removed while the run was writing" in err, err
    assert "intact" not in err and "Traceback" not in err


# -- sweeps and fits ------------------------------------------------------------------------------

def test_a_sweep_into_a_folder_of_other_files_is_refused(tmp_path):
    d = tmp_path / "S"
    files = _user_files(d)
    args = ["sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", d, "--set", "time.end=10 min",
            "--set", "domain.cells=20", "--param", "model.traction.xi=2 Pa"]
    r = run_cellmig(*args)
    assert r.returncode == 2 and f"{d} holds files cellmig did not write" in r.stderr, r.stdout + r.stderr
    _intact(d, files)
    assert not (d / "summary.csv").exists()
    r = run_cellmig(*args, "--force")
    assert r.returncode == 0, r.stdout + r.stderr
    _intact(d, files)
    # a rerun: the completed point is skipped; another value's point runs beside it
    r = run_cellmig(*args[:-1], "model.traction.xi=2 Pa,4 Pa")
    assert r.returncode == 0 and "skipped" in r.stdout, r.stdout + r.stderr


FIT_SETS = ["domain.cells=12", "time.end=1 h", "time.dt=600 s", "output.fields=false", "output.figures=false"]


def _fit_args(tmp_path, out, slow=False):
    import numpy as np

    from cellmig.config import load_config
    from cellmig.fit import data
    from cellmig.fit.sensitivity import run_with_sensitivities
    cfg = load_config(os.path.join(ROOT, "configs/gradient_i.yaml"), FIT_SETS)[0]
    times = np.arange(1, 7) * 600.0
    vals = run_with_sensitivities(cfg, [], [], times, ["x_min", "x_max"])[0]
    d = tmp_path / "d.csv"
    data.write(str(d), times, ["x_min", "x_max"], vals, np.full_like(vals, 0.1), time_unit="h")
    # slow: every use stops the fit by a signal after its first model run; the rest must still be
    # running then, also on a loaded machine
    sets = FIT_SETS + (["domain.cells=400", "time.dt=" + (slow if isinstance(slow, str) else "5 s")] if slow else [])
    return ["fit", os.path.join(ROOT, "configs/gradient_i.yaml"), *sum((["--set", s] for s in sets), []),
            "--set", "model.flow_rule.gamma=2e-5 um/(kPa*s)", "--data", d,
            "--free", "model.flow_rule.gamma=1e-7 um/(kPa*s)..1e-3 um/(kPa*s)", "-o", out]


def _fit_record(out):
    try:
        return json.load(open(os.path.join(out, "fit.json")))
    except (OSError, ValueError):
        return {}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_fit_says_so_with_the_runs_it_tried(tmp_path, sig):
    """A fit killed by SIGTERM or SIGINT leaves fit.json recording the runs it made and how it ended."""
    out = tmp_path / "fit"
    # steps of 2 s: a fit that is still running when the signal comes after its first run,
    # however the two cores are shared
    p = _start(*_fit_args(tmp_path, out, slow="2 s"))
    assert _wait_for(lambda: len(_fit_record(out).get("runs", [])) >= 1, 120), _end(p)
    rec = _fit_record(out)
    assert rec["status"] == "running" and "--set" not in rec["sets"]
    assert "model.flow_rule.gamma=2e-5 um/(kPa*s)" in rec["sets"] and "fit" in rec["command"]
    _end(p, sig)
    assert p.returncode == 128 + sig
    rec = _fit_record(out)
    assert rec["status"] == "interrupted" and signal.Signals(sig).name in rec["reason"], rec
    assert rec["runs"] and all("chi2" in r and "model.flow_rule.gamma" in r["parameters"] for r in rec["runs"])


def test_a_killed_fit_is_recognised_and_a_refit_never_shows_the_old_result(tmp_path):
    """A finished fit is not refitted without --force; a refit with --force that is killed
    leaves its own fit.json (running, then named an interrupted fit), not the old converged one."""
    out = tmp_path / "fit"
    args = _fit_args(tmp_path, out)
    r = run_cellmig(*args)
    assert r.returncode == 0 and _fit_record(out)["status"] == "converged", r.stdout + r.stderr
    assert "  run 1: gamma = " in r.stdout          # progress as it goes
    r = run_cellmig(*args)
    assert r.returncode == 2 and "holds a finished fit" in r.stderr and "--force" in r.stderr, r.stderr
    slow = _fit_args(tmp_path, out, slow=True)
    p = _start(*slow, "--force")
    assert _wait_for(lambda: _fit_record(out).get("status") == "running", 120), _end(p)
    assert not (out / "best_run" / "run.json").exists()       # the old fit's best run went with it
    _end(p, signal.SIGKILL)
    assert _fit_record(out)["status"] == "running"
    r = run_cellmig(*args)
    assert r.returncode == 2 and "holds an interrupted fit" in r.stderr and "ended without a word" in r.stderr, \
        r.stderr


def test_a_second_fit_into_a_folder_in_use_is_refused(tmp_path):
    out = tmp_path / "fit"
    p = _start(*_fit_args(tmp_path, out, slow=True))
    try:
        assert _wait_for(lambda: _fit_record(out).get("status") == "running", 120)
        r = run_cellmig(*_fit_args(tmp_path, out), "--force")
        assert r.returncode == 2 and f"is in use by pid {p.pid}" in r.stderr, r.stderr
    finally:
        _end(p)


# -- review of the change: links, forged records, signals in a fit's best run, killed runs, MPI ---------

def _completed(d, *more):
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, "--set", "output.checkpoint_every=1", *more)
    assert r.returncode == 0, r.stdout + r.stderr


def test_symbolic_links_inside_a_run_folder_are_refused_for_run_and_restart(tmp_path):
    """Symbolic links inside a run folder (fields/, checkpoints/, history.csv, run.log) are
    refused by `run --force`, by restart and by a failed run's replacement: nothing is
    written through them."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_text("k")
    d = tmp_path / "s1"
    d.mkdir()
    (d / "notes.txt").write_text("n")
    os.symlink(outside, d / "fields")
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, "--force")
    assert r.returncode == 2 and f"{d}/fields is a symbolic link" in r.stderr, r.stdout + r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and sorted(os.listdir(outside)) == ["keep.txt"]
    # restart: a completed run whose history.csv is made a link to someone's file
    k = tmp_path / "k"
    _completed(k)
    victim = tmp_path / "victim.csv"
    victim.write_text("theirs\n")
    os.remove(k / "history.csv")
    os.symlink(victim, k / "history.csv")
    r = run_cellmig("restart", k, "--until", "2 h", "-q")
    assert r.returncode == 2 and f"{k}/history.csv is a symbolic link" in r.stderr, r.stdout + r.stderr
    assert victim.read_text() == "theirs\n"
    # a failed run (replaced without --force) whose run.log is a link
    f = tmp_path / "f"
    _completed(f)
    info = json.load(open(f / "run.json"))
    json.dump({**info, "status": "failed", "reason": "test"}, open(f / "run.json", "w"))
    os.remove(f / "run.log")
    os.symlink(victim, f / "run.log")
    r = run_cellmig("run", PAPER, "-o", f, *SHORT)
    assert r.returncode == 2 and f"{f}/run.log is a symbolic link" in r.stderr, r.stdout + r.stderr
    assert victim.read_text() == "theirs\n"
    # the folder itself may be a link (the user's -o on scratch)
    os.symlink(outside, tmp_path / "scratch")
    r = run_cellmig("run", PAPER, "-o", tmp_path / "scratch" / "run", *SHORT)
    assert r.returncode == 0 and (outside / "run" / "run.json").exists(), r.stdout + r.stderr


def test_a_forged_written_record_does_not_remove_a_users_file(tmp_path):
    """`run --force` removes only what cellmig wrote: fig/thesis.tex listed in an old run.json's `written` stays."""
    d = tmp_path / "run"
    _completed(d)
    (d / "fig").mkdir()
    (d / "fig" / "thesis.tex").write_text("tex")
    (d / "thesis.tex").write_text("top")
    (d / "fields" / "mine.tif").write_text("tif")
    info = json.load(open(d / "run.json"))
    info["written"] += ["fig/thesis.tex", "thesis.tex", "fields/mine.tif"]
    json.dump(info, open(d / "run.json", "w"))
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, "--force")
    assert r.returncode == 0, r.stdout + r.stderr
    _intact(d, {"fig/thesis.tex": "tex", "thesis.tex": "top", "fields/mine.tif": "tif"})


def test_a_restart_with_nothing_to_run_after_a_sigkill_marks_the_run_killed(tmp_path):
    """When a segment is marked killed, the run's top-level status is no longer `running` either."""
    d = tmp_path / "run"
    p = _start("run", PAPER, "-o", d, *LONG)
    assert _wait_for(_running_with_checkpoint(d))
    _end(p, signal.SIGKILL)
    r = run_cellmig("restart", d, "--until", "1 s", "-q")
    assert r.returncode == 0 and "nothing to run" in r.stderr, r.stdout + r.stderr
    info = json.load(open(d / "run.json"))
    assert info["segments"][0]["status"] == "killed" and info["status"] == "killed", info
    assert "SIGKILL" in info["reason"]
    r = run_cellmig("run", PAPER, "-o", d, *SHORT)       # still said to be continued by a restart
    assert r.returncode == 2 and "ended without a word" in r.stderr and f"cellmig restart {d}" in r.stderr, r.stderr


def test_sigterm_during_a_fits_best_run_is_sigterm_and_keeps_the_fitted_parameters(tmp_path):
    """SIGTERM during the fit's best run ends it as SIGTERM (exit 143), and fit.json keeps the
    fitted parameters, their standard errors and the covariance."""
    out = tmp_path / "fit"
    p = _start(*_fit_args(tmp_path, out, slow=True))
    assert _wait_for(lambda: _status(out / "best_run") == "running", 240), _end(p)
    _, err = _end(p, signal.SIGTERM)
    assert p.returncode == 143, err
    assert "interrupted by SIGTERM" in err and "SIGINT" not in err, err
    rec = _fit_record(out)
    assert rec["status"] == "interrupted" and "SIGTERM" in rec["reason"], rec
    gamma = rec["parameters"]["model.flow_rule.gamma"]
    assert gamma["value"] > 0 and gamma["stderr"] >= 0 and rec["covariance"], rec


@pytest.mark.parametrize("ranks", [1, 2])
def test_an_unexpected_error_while_claiming_reaches_every_rank(tmp_path, ranks):
    """An exception on rank 0 inside claim() other than a refusal (a RecursionError in a folder
    of deeply nested empty directories) is one error line on every rank; no rank waits."""
    d = tmp_path / "deep"
    os.makedirs(os.path.join(d, *["a"] * 700))
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, ranks=ranks, timeout=60)
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]      # mpiexec adds its own words
    assert r.returncode == 1 and len(err) == 1 and err[0].startswith(f"error: cannot use the run folder {d}"), \
        r.stdout + r.stderr
    assert "Traceback" not in r.stderr


def test_a_refit_with_force_over_a_converged_fit_runs_its_best_run(tmp_path):
    """A refit with --force over a converged fit removed the old best run's files but its
    run.log, and the new best run then refused best_run/ as a folder of other files (exit 2)."""
    out = tmp_path / "fit"
    args = _fit_args(tmp_path, out)
    run_cellmig(*args, check=True)
    (out / "best_run" / "mine.txt").write_text("m")       # a user's file beside the best run stays
    r = run_cellmig(*args, "--force")
    assert r.returncode == 0 and _fit_record(out)["status"] == "converged", r.stdout + r.stderr
    assert _status(out / "best_run") == "completed" and (out / "best_run" / "mine.txt").read_text() == "m"


def test_a_rerun_with_a_config_viewer_replaces_its_own_run(tmp_path):
    """A config viewer's file (`ksp_view: ':ksp.txt'`) is the run's: `--force` over that run,
    and a sweep's rerun of a changed point, write it again and complete (they removed the old
    run first and then refused its viewer file as someone else's). A user's file of that name
    in a folder is still refused."""
    viewer = ["--set", "solver.petsc_options={ksp_view: ':ksp.txt'}"]
    d = tmp_path / "v1"
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, *viewer)
    assert r.returncode == 0 and (d / "ksp.txt").exists(), r.stdout + r.stderr
    first = (d / "ksp.txt").stat().st_mtime_ns
    r = run_cellmig("run", PAPER, "-o", d, *SHORT, *viewer, "--force")
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.load(open(d / "run.json"))["status"] == "completed"
    assert (d / "ksp.txt").stat().st_mtime_ns != first and (d / "checkpoints").is_dir()
    sw = tmp_path / "sw"
    for end in ("1 h", "2 h"):
        r = run_cellmig("sweep", PAPER, "--set", f"time.end={end}", "--set", "output.figures=false", *viewer,
                        "--param", "model.traction.xi=8 Pa", "-o", sw)
        assert r.returncode == 0, r.stdout + r.stderr
    assert json.load(open(sw / "xi=8_Pa" / "run.json"))["t"] == 7200
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "ksp.txt").write_text("my notes")
    r = run_cellmig("run", PAPER, "-o", mine, *SHORT, *viewer, "--force")
    assert r.returncode == 2 and "ksp.txt" in r.stderr, r.stdout + r.stderr
    assert (mine / "ksp.txt").read_text() == "my notes"
