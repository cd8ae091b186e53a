"""The cellmig command end to end: bad configs, run folders, sweeps, restarts, signals, MPI."""
import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import CELLMIG, ENV, PAPER, ROOT, run_cellmig

BAD = os.path.join(ROOT, "tests", "bad_configs")
SHORT = ["--set", "time.end=1 h", "--set", "output.every=10", "--set", "output.checkpoint_every=20"]


# file, line, what the message must say
BAD_CASES = [
    ("wrong_units.yaml", 5, "model.material.mu: expected a pressure"),
    ("unknown_key.yaml", 3, "model.materail: unknown key; did you mean 'material'?"),
    ("misspelt_type.yaml", 3, "unknown material type 'neo_hooken'; did you mean 'neo_hookean'?"),
    ("negative_modulus.yaml", 5, "model.material.mu: must be > 0 kPa"),
    ("missing_mesh.yaml", 4, "domain.file: file 'no_such_mesh.msh' does not exist"),
    ("malformed_yaml.yaml", 4, "malformed YAML"),
    ("python_tag.yaml", 2, "is not allowed"),
    ("empty_domain.yaml", 4, "domain.length: must be > 0 um"),
    ("wrong_reduction.yaml", 4, "reduction 'membrane' is 2D but the domain 'interval' is 1D"),
    ("bare_number.yaml", 3, 'model.height: expected a length with its unit, e.g. "6 um"'),
    ("unsafe_formula.yaml", 5, "is not allowed"),
    ("dt_longer_than_run.yaml", 4, "time.dt: the step"),
    ("wrong_time_unit.yaml", 3, 'time.end: expected a time, got "8 kPa"'),
    ("unknown_section.yaml", 2, "domian: unknown key; did you mean 'domain'?"),
    ("bad_cells.yaml", 2, "domain.cells: expected a positive whole number of cells"),
    ("formula_overflow.yaml", 5, "model.substrate.expression: formula '9**9**9 + x': exponent 3.8742e+08 is too large"),
    ("formula_not_finite.yaml", 5, "model.substrate.expression: formula '20 + log(x)' is not finite on the domain"),
]


@pytest.mark.parametrize("name,line,message", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_config_is_named_with_file_and_line(name, line, message, capsys):
    from cellmig.cli import main
    with pytest.raises(SystemExit) as exc:
        main(["validate", os.path.join(BAD, name)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"{name}:{line}:" in err, err
    assert message in err, err
    assert "Traceback" not in err


def test_bad_config_via_the_command_is_exit_2_without_traceback(tmp_path):
    r = run_cellmig("run", os.path.join(BAD, "wrong_units.yaml"), "-o", str(tmp_path / "r"))
    assert r.returncode == 2
    assert "wrong_units.yaml:5: model.material.mu: expected a pressure" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "r").exists()          # found before anything was made


def test_set_overrides_with_units_and_their_errors(capsys):
    from cellmig.cli import main
    from cellmig.config import load_config
    cfg, _ = load_config(None, ['model.material.mu=5 kPa', 'time.end=2 h'])
    assert cfg["model"]["material"]["mu"] == 5.0 and cfg["time"]["end"] == 7200.0
    with pytest.raises(SystemExit):
        main(["validate", os.path.join(ROOT, "configs", "homogeneous.yaml"), "--set", "model.material.mu=5 um"])
    assert "--set: model.material.mu: expected a pressure" in capsys.readouterr().err


def test_schema_and_plugins():
    r = run_cellmig("schema", check=True)
    schema = json.loads(r.stdout)
    mats = schema["properties"]["model"]["properties"]["material"]["oneOf"]
    assert any(m["title"] == "neo_hookean" and "mu" in m["properties"] for m in mats)
    r = run_cellmig("plugins", check=True)
    assert "neo_hookean" in r.stdout and "kPa" in r.stdout and "[built-in]" in r.stdout


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_run_writes_a_complete_folder(tmp_path):
    d = tmp_path / "run"
    run_cellmig("run", PAPER, "-o", str(d), "--quiet", *SHORT, check=True)
    for f in ("fields.pvd", "history.csv", "profile.csv", "run.json", "config.resolved.yaml", "run.log",
              "expansion.png", "profile.png", "checkpoints/last.h5"):
        assert (d / f).exists(), f
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "completed" and info["mpi_size"] == 1 and info["petsc"].startswith("3.")
    hist = _rows(d / "history.csv")
    assert len(hist) == 61 and float(hist[-1]["t"]) == 3600.0
    # the resolved config is itself a valid config that gives the same run
    from cellmig.config import load_config
    a, _ = load_config(str(d / "config.resolved.yaml"))
    b, _ = load_config(PAPER, SHORT[1::2])
    assert a == b
    r = run_cellmig("plot", str(d), check=True)
    assert "expansion.png" in r.stdout


def test_restart_gives_the_uninterrupted_result(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    run_cellmig("run", PAPER, "-o", str(full), "-q", "--set", "time.end=2 h", "--set", "output.checkpoint_every=60", check=True)
    run_cellmig("run", PAPER, "-o", str(part), "-q", "--set", "time.end=1 h", check=True)
    run_cellmig("restart", str(part), "--until", "2 h", "-q", check=True)
    a, b = _rows(full / "profile.csv"), _rows(part / "profile.csv")
    ua = np.array([float(r["u_x"]) for r in a])
    ub = np.array([float(r["u_x"]) for r in b])
    assert np.abs(ua - ub).max() <= 1e-8 * np.abs(ua).max()
    ha, hb = _rows(full / "history.csv"), _rows(part / "history.csv")
    assert [r["step"] for r in ha] == [r["step"] for r in hb]       # appended, not rewritten
    assert json.loads((part / "run.json").read_text())["status"] == "completed"


def test_sigterm_leaves_checkpoint_pvd_and_status_interrupted(tmp_path):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader
    d = tmp_path / "run"
    p = subprocess.Popen(CELLMIG + ["run", PAPER, "-o", str(d), "-q", "--set", "time.end=200 h", "--set", "output.every=5"],
                         cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline:
        if (d / "history.csv").exists() and len((d / "history.csv").read_text().splitlines()) > 30:
            break
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM, err
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "interrupted" and "SIGTERM" in info["reason"]
    assert (d / "checkpoints" / "last.h5").exists()
    import xml.etree.ElementTree as ET
    files = [e.get("file") for e in ET.parse(d / "fields.pvd").getroot().iter("DataSet")]
    r = vtkXMLUnstructuredGridReader()
    r.SetFileName(str(d / files[-1]))
    r.Update()
    assert r.GetOutput().GetNumberOfPoints() == 251


def test_sweep_runs_records_failures_and_skips_done_points(tmp_path):
    base = tmp_path / "sweep"
    args = ["sweep", os.path.join(ROOT, "configs", "gradient_i.yaml"), "-o", str(base),
            "--set", "time.end=30 min", "--set", "time.dt_min=60 s", "--set", "solver.snes_rtol=1e-14",
            "--set", "solver.snes_atol=1e-30", "--param", "solver.snes_max_it=1,25"]
    r = run_cellmig(*args)
    assert r.returncode == 1                      # one point failed, the other ran on
    rows = {row["point"]: row for row in _rows(base / "summary.csv")}
    assert rows["snes_max_it=1"]["status"] == "failed" and "time step failed" in rows["snes_max_it=1"]["reason"]
    assert rows["snes_max_it=25"]["status"] == "completed"
    r2 = run_cellmig(*args)
    assert "snes_max_it=25: completed earlier with the same config and versions, skipped" in r2.stdout
    assert "snes_max_it=1: rerun: the earlier run is failed" in r2.stdout


def test_sweep_and_run_under_mpi(tmp_path):
    base = tmp_path / "mpisweep"
    r = run_cellmig("sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", str(base), "--set", "time.end=1 h",
                "--param", "model.traction.xi=4 Pa,8 Pa", ranks=2, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = _rows(base / "summary.csv")
    assert [row["status"] for row in rows] == ["completed", "completed"]
    assert float(rows[1]["x_centroid"]) > float(rows[0]["x_centroid"]) > 0
    assert r.stdout.count("summary:") == 1       # only rank 0 prints
    d = tmp_path / "mpirun"
    run_cellmig("run", os.path.join(ROOT, "configs", "membrane_strip.yaml"), "-o", str(d), "-q",
            "--set", "time.end=30 min", ranks=2, check=True)
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "completed" and info["mpi_size"] == 2
    assert (d / "fields" / "fields_000000_1.vtu").exists()


def test_restart_on_two_ranks(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    cfg = os.path.join(ROOT, "configs", "membrane_strip.yaml")
    run_cellmig("run", cfg, "-o", str(full), "-q", "--set", "time.end=40 min", ranks=2, check=True)
    run_cellmig("run", cfg, "-o", str(part), "-q", "--set", "time.end=20 min", ranks=2, check=True)
    run_cellmig("restart", str(part), "--until", "40 min", "-q", ranks=2, check=True)
    a, b = _rows(full / "profile.csv"), _rows(part / "profile.csv")
    ua = np.array([float(r["u_x"]) for r in a])
    ub = np.array([float(r["u_x"]) for r in b])
    assert np.abs(ua - ub).max() <= 1e-8 * np.abs(ua).max()


def test_error_on_one_rank_ends_all_ranks_promptly(tmp_path):
    # a rank left waiting in a collective would hang: the timeout fails the test then
    r = run_cellmig("run", PAPER, "-o", str(tmp_path / "r"), "-q", "--set", "time.end=1 h", "--set",
                    "solver.petsc_options={pc_type: no_such_pc}", ranks=2, timeout=60)
    assert r.returncode != 0
    assert "no_such_pc" in (r.stderr + r.stdout)


TINY = ["--set", "domain.cells=50", "--set", "output.fields=false", "--set", "output.figures=false"]


def test_sweep_reruns_a_point_whose_resolved_config_changed(tmp_path):
    """A point is skipped only when the config it would run is the one it ran with."""
    base = tmp_path / "S"
    args = ["sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", str(base), *TINY,
            "--param", "model.traction.xi=2 Pa,4 Pa"]
    run_cellmig(*args, "--set", "time.end=10 min", check=True)
    short = {r["point"]: float(r["x_centroid"]) for r in _rows(base / "summary.csv")}
    r = run_cellmig(*args, "--set", "time.end=20 min", check=True)
    assert "skipped" not in r.stdout
    assert "xi=2_Pa: rerun: the config changed (time.end: 600 s -> 1200 s)" in r.stdout, r.stdout
    rows = _rows(base / "summary.csv")
    for row in rows:                                # the 20-min numbers, not the 10-min ones
        assert float(row["x_centroid"]) > 1.5 * short[row["point"]]
        assert float(row["t_end"]) == 1200.0
    info = json.loads((base / "xi=2_Pa" / "run.json").read_text())
    assert info["t"] == 1200.0
    r = run_cellmig(*args, "--set", "time.end=20 min", check=True)
    assert r.stdout.count("completed earlier with the same config and versions, skipped") == 2, r.stdout
    assert [float(row["x_centroid"]) for row in _rows(base / "summary.csv")] == [float(row["x_centroid"]) for row in rows]
    # a changed cellmig version also reruns: pretend the point ran under another version
    info["fingerprint"]["cellmig"] = "0.0.0-other"
    (base / "xi=2_Pa" / "run.json").write_text(json.dumps(info))
    r = run_cellmig(*args, "--set", "time.end=20 min", check=True)
    assert "xi=2_Pa: rerun: cellmig 0.0.0-other -> " in r.stdout, r.stdout
    assert "xi=4_Pa: completed earlier" in r.stdout


@pytest.mark.parametrize("param", ["model.traction.xi=", "model.traction.xi= , ", "model.traction.xi"])
def test_sweep_with_no_values_is_an_error(tmp_path, param):
    r = run_cellmig("sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", str(tmp_path / "S"), "--param", param)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--param" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "S").exists()


def test_gamma_on_a_uniform_substrate_is_a_warning_not_a_silent_no_op(tmp_path):
    d = tmp_path / "r"
    run_cellmig("run", PAPER, "-o", str(d), "-q", *TINY, "--set", "time.end=2 min",
            "--set", "model.flow_rule.gamma=0.01 um/(MPa*s)", check=True)
    info = json.loads((d / "run.json").read_text())
    w = [x for x in info["warnings"] if "gamma" in x]
    assert len(w) == 1 and "uniform" in w[0] and "no effect" in w[0], info["warnings"]
    assert "gamma" in (d / "run.log").read_text()


def test_a_profile_substrate_narrower_than_the_monolayer_is_a_warning(tmp_path):
    (tmp_path / "E.csv").write_text("x,E\n-100,10\n100,30\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("domain: {type: interval, length: 300 um, cells: 30}\n"
                   "model:\n  substrate: {type: profile, file: E.csv}\n"
                   "time: {end: 2 min, dt: 60 s}\noutput: {fields: false, figures: false}\n")
    d = tmp_path / "r"
    run_cellmig("run", str(cfg), "-o", str(d), "-q", check=True)
    w = json.loads((d / "run.json").read_text())["warnings"]
    assert any("E.csv covers x in [-100, 100] um" in x and "[-150, 150] um" in x for x in w), w


def test_substrate_leaving_its_physical_range_is_in_summary_csv(tmp_path):
    base = tmp_path / "S"
    run_cellmig("sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", str(base), *TINY, "--set", "time.end=2 min",
            "--param", "model.substrate.E0=5 kPa,30 kPa", check=True)
    rows = {r["point"]: r for r in _rows(base / "summary.csv")}
    assert "E_s <= 0 under the monolayer" in rows["E0=5_kPa"]["warnings"]
    assert "E_s" not in rows["E0=30_kPa"]["warnings"]


def test_restart_until_not_after_the_checkpoint_warns_and_records_it(tmp_path):
    d = tmp_path / "r"
    run_cellmig("run", PAPER, "-o", str(d), "-q", *TINY, "--set", "time.end=20 min", check=True)
    hist = (d / "history.csv").read_text()
    r = run_cellmig("restart", str(d), "--until", "10 min", "-q")
    assert r.returncode == 0
    assert "warning: restart --until 600 s is not after the checkpoint at t = 1200 s: nothing to run" in r.stderr, r.stderr
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "completed" and info["t"] == 1200.0
    assert any("not after the checkpoint" in w for w in info["warnings"])
    assert (d / "history.csv").read_text() == hist


def test_progress_to_a_pipe_has_no_carriage_returns_or_ansi_codes(tmp_path):
    """Under mpiexec the ranks' stdout is a pseudo-terminal even when mpiexec's is a pipe."""
    for mpi in (False, True):
        r = run_cellmig("run", PAPER, "-o", str(tmp_path / f"r{mpi}"), *TINY, "--set", "time.end=10 min", ranks=2 if mpi else 1, check=True)
        assert "\r" not in r.stdout and "\x1b" not in r.stdout, repr(r.stdout[:300])
        assert "status: completed" in r.stdout


def test_progress_on_a_terminal_is_one_updating_line(tmp_path):
    import pty
    master, slave = pty.openpty()
    p = subprocess.Popen(CELLMIG + ["run", PAPER, "-o", str(tmp_path / "r"), *TINY, "--set", "time.end=10 min"],
                         cwd=ROOT, env=ENV, stdout=slave, stderr=subprocess.DEVNULL)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    assert p.wait(timeout=60) == 0
    assert b"\r\x1b[K" in out and b"step 10" in out


def test_a_closed_stdout_pipe_does_not_leave_the_run_running(tmp_path):
    d = tmp_path / "r"
    p = subprocess.Popen(CELLMIG + ["run", PAPER, "-o", str(d), *TINY, "--set", "time.end=2 h"], cwd=ROOT, env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()                    # like `cellmig run | head -1`
    assert b"cellmig" in first
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 0, err
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "completed", info
    assert "Traceback" not in err and "PETSC ERROR" not in err, err
    assert "stdout closed" in (d / "run.log").read_text()
    assert float(_rows(d / "history.csv")[-1]["t"]) == 7200.0


def test_restart_from_a_bad_checkpoint_says_which_file_and_what(tmp_path):
    """Truncated, foreign, garbage or other-mesh checkpoints: one line naming the file, exit 2."""
    import shutil
    good = tmp_path / "good"
    run_cellmig("run", PAPER, "-o", str(good), "-q", "--set", "time.end=10 min", "--set", "output.figures=false", check=True)
    ck = good / "checkpoints" / "last.h5"
    blob = ck.read_bytes()
    other = tmp_path / "other"
    run_cellmig("run", PAPER, "-o", str(other), "-q", "--set", "time.end=10 min", "--set", "domain.cells=40",
            "--set", "output.figures=false", check=True)

    def damaged(name, write):
        d = tmp_path / name
        shutil.copytree(good, d)
        write(d / "checkpoints" / "last.h5")
        return d

    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, temperature=np.zeros(3))
    from petsc4py import PETSc
    foreign_h5 = str(tmp_path / "foreign.h5")
    v = PETSc.Vec().createSeq(5, comm=PETSc.COMM_SELF)
    v.setName("temperature")
    w = PETSc.ViewerHDF5().create(foreign_h5, "w", comm=PETSc.COMM_SELF)
    v.view(w)
    w.destroy()
    v.destroy()
    cases = {
        "truncated": (lambda p: p.write_bytes(blob[: len(blob) // 2]), "truncated"),
        "empty": (lambda p: p.write_bytes(b""), "truncated"),
        "foreign": (lambda p: p.write_bytes(foreign.read_bytes()), "not a cellmig checkpoint"),
        "text": (lambda p: p.write_text("hello\n"), "truncated or is not a cellmig checkpoint"),
        "foreign_hdf5": (lambda p: p.write_bytes(open(foreign_h5, "rb").read()), "not a cellmig checkpoint"),
        "othermesh": (lambda p: p.write_bytes((other / "checkpoints" / "last.h5").read_bytes()),
                      "does not match this mesh"),
    }
    for name, (write, says) in cases.items():
        d = damaged(name, write)
        r = run_cellmig("restart", str(d), "--until", "20 min", "-q")
        assert r.returncode == 2, (name, r.stdout, r.stderr)
        assert str(d / "checkpoints" / "last.h5") in r.stderr and says in r.stderr, (name, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout and len(r.stderr.strip().splitlines()) == 1, (name, r.stderr)
    # the untouched run still restarts
    run_cellmig("restart", str(good), "--until", "20 min", "-q", check=True)


def test_plot_compare_overlays_runs_labelled_by_what_differs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d, mu in ((a, "2.5 kPa"), (b, "5 kPa")):
        run_cellmig("run", PAPER, "-o", str(d), "-q", *TINY, "--set", "time.end=10 min", "--set", f"model.material.mu={mu}",
                check=True)
    out = tmp_path / "cmp.png"
    r = run_cellmig("plot", "--compare", str(a), str(b), "-o", str(out), check=True)
    assert out.exists() and out.stat().st_size > 10000
    assert "model.material.mu = 2.5 kPa" in r.stdout and "model.material.mu = 5 kPa" in r.stdout, r.stdout
    r = run_cellmig("plot", "--compare", str(a), str(tmp_path / "nothing"))
    assert r.returncode == 2 and "not a run folder" in r.stderr


def test_plot_compare_of_a_sweep_uses_the_swept_values(tmp_path):
    base = tmp_path / "S"
    r = run_cellmig("sweep", os.path.join(ROOT, "configs", "sweep_xi.yaml"), "-o", str(base), *TINY,
                "--set", "time.end=10 min", "--param", "model.traction.xi=2 Pa,4 Pa", check=True)
    assert "profiles.png: xi = 2 Pa, xi = 4 Pa" in r.stdout, r.stdout
    r = run_cellmig("plot", "--compare", str(base), check=True)
    assert (base / "compare.png").exists()
    assert "xi = 2 Pa" in r.stdout and "xi = 4 Pa" in r.stdout


def test_sweep_reruns_a_point_when_a_plugin_module_changed(tmp_path):
    lab = tmp_path / "mylab.py"
    src = ("from cellmig.materials.neohookean import NeoHookean\nfrom cellmig.registries import MATERIALS\n\n"
           "@MATERIALS.register('my_nh', source='mylab')\nclass MyNH(NeoHookean):\n    '''neo-Hookean'''\n")
    lab.write_text(src)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("plugins: [mylab]\ndomain: {type: interval, cells: 20}\nmodel:\n  material: {type: my_nh}\n"
                   "time: {end: 2 min}\noutput: {fields: false, figures: false}\n")
    env = dict(ENV, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = ["sweep", cfg, "-o", tmp_path / "S", "--param", "model.material.mu=2 kPa", "--allow-plugin", "mylab"]
    run = lambda: run_cellmig(*args, env=env, timeout=120)
    assert run().returncode == 0
    assert "completed earlier" in run().stdout
    lab.write_text(src + "# a changed law\n")
    r = run()
    assert "rerun: model.material from mylab (file sha256 " in r.stdout, r.stdout


def test_a_run_without_mpiexec_starts_mpi_as_a_quick_singleton_and_leaves_launched_ones_alone():
    """The `cellmig` command sets Open MPI's quick-singleton parameters (no UCX, no daemon)
    only in a process that starts MPI alone and only where the user did not set them; MPI
    then works (a one-process COMM_WORLD, a collective)."""
    code = ("import os, sys; import cellmig.cli as c; "
            "e = dict(OMPI_COMM_WORLD_SIZE='2'); print(c.quick_singleton_mpi(e), sorted(e)); "
            "u = dict(OMPI_MCA_pml='ucx'); c.quick_singleton_mpi(u); print(u['OMPI_MCA_pml']); "
            "print(c.quick_singleton_mpi()); from mpi4py import MPI; "
            "print(MPI.COMM_WORLD.Get_size(), MPI.COMM_WORLD.allreduce(3), os.environ['OMPI_MCA_pml']); "
            "print(c.quick_singleton_mpi())")
    env = {k: v for k, v in ENV.items() if not k.startswith(("OMPI_MCA_pml", "OMPI_MCA_osc", "OMPI_MCA_ess",
                                                                      "OMPI_COMM_WORLD", "PMIX_", "PMI_"))}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:5] == ["False ['OMPI_COMM_WORLD_SIZE']", "ucx", "True", "1 3 ob1", "False"]


def test_progress_eta_of_a_graded_fixed_step_run_counts_steps_not_the_share_of_time(tmp_path, capsys, monkeypatch):
    """A graded start's first step is tiny (7 s of 8 h): the ETA after it is the wall time
    per step times the steps left at the nominal step, not the share of time done (that
    said 871 s for a 3 s run)."""
    from mpi4py import MPI

    from cellmig.app.runner import RunFolder
    monkeypatch.setattr("cellmig.app.runner.interactive_stdout", lambda: False)
    f = RunFolder(str(tmp_path), MPI.COMM_SELF)
    f.progress(7.03, 28800.0, 7.03, 3, 1, 0.05, steps_done=1, dt_nominal=450.0)
    f.progress(7.03, 28800.0, 7.03, 3, 1, 0.05)             # adaptive: the share of time
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("t =")]
    eta = [float(ln.split("ETA")[1].split()[0]) for ln in lines]
    assert eta[0] == pytest.approx(0.05 * 64, rel=1e-9)      # ceil((28800 − 7.03) / 450) = 64 steps left
    assert eta[1] == pytest.approx(0.05 * (28800 - 7.03) / 7.03, rel=1e-3)
