"""PETSc's conventions: options from the command line reach PETSc and win over the config."""
import json

from cellmig.core import options as petsc_options
from conftest import PAPER, ROOT, run_cellmig

SHORT = ["--set", "time.end=10 min", "--set", "output.figures=false", "--set", "output.fields=false"]


def test_command_line_is_split_between_cellmig_and_petsc():
    ours, petsc = petsc_options.split_command_line(
        ["run", "configs/homogeneous.yaml", "-snes_monitor", "--set", "time.dt=1 min", "-ksp_type", "gmres",
         "-o", "d", "-ksp_rtol", "1e-8", "-q"])
    assert ours == ["run", "configs/homogeneous.yaml", "--set", "time.dt=1 min", "-o", "d", "-q"]
    assert petsc == ["-snes_monitor", "-ksp_type", "gmres", "-ksp_rtol", "1e-8"]
    # a flag right before the config does not swallow it; after `--` everything is PETSc's
    ours, petsc = petsc_options.split_command_line(["run", "-snes_monitor", "c.yaml", "--", "-pc_type", "lu", "-x"])
    assert ours == ["run", "c.yaml"] and petsc == ["-snes_monitor", "-pc_type", "lu", "-x"]
    assert petsc_options.parse(["-a", "1", "-b", "-c", "-2.5"]) == {"a": "1", "b": "", "c": "-2.5"}


def test_snes_monitor_and_a_krylov_solver_from_the_command_line_take_effect(tmp_path):
    d = tmp_path / "r"
    # the config asks for a direct solve; the command line wins
    r = run_cellmig("run", PAPER, "-o", str(d), "-q", *SHORT, "--set", "solver.petsc_options={ksp_type: preonly, pc_type: lu}",
                "-snes_monitor", "-ksp_type", "gmres", "-pc_type", "ilu", "-ksp_view")
    assert r.returncode == 0, r.stderr
    assert "SNES Function norm" in r.stdout
    assert "KSP Object: 1 MPI process" in r.stdout and "type: gmres" in r.stdout and "type: ilu" in r.stdout
    assert "type: preonly" not in r.stdout and "type: lu" not in r.stdout
    info = json.loads((d / "run.json").read_text())
    po = info["petsc_options"]
    assert po["ksp_type"] == {"value": "gmres", "from": "user"} and po["pc_type"]["value"] == "ilu"
    assert po["ts_type"] == {"value": "beuler", "from": "cellmig"}
    # the same answer as the direct solve (GMRES+ILU converges to the solver tolerance)
    r2 = run_cellmig("run", PAPER, "-o", str(tmp_path / "direct"), "-q", *SHORT)
    a = json.loads((d / "run.json").read_text())["summary"]
    b = json.loads((tmp_path / "direct" / "run.json").read_text())["summary"]
    assert r2.returncode == 0 and abs(a["x_max"] - b["x_max"]) < 1e-6


def test_log_view_lands_in_the_run_folder(tmp_path):
    d = tmp_path / "r"
    r = run_cellmig("run", PAPER, "-o", str(d), "-q", *SHORT, "--", "-log_view")
    assert r.returncode == 0, r.stderr
    text = (d / "petsc_log_view.txt").read_text()
    assert "PETSc Performance Summary" in text and "SNESSolve" in text and "TSStep" in text


def test_a_solvers_options_do_not_leak_into_the_next_one():
    from mpi4py import MPI
    from petsc4py import PETSc

    import mms
    from cellmig.core.timestepping import TimeIntegrator, TimeSettings
    seen = []
    # options that are not cellmig defaults, so that only a release can take them out again
    for opts in ({"ksp_type": "gmres", "ksp_max_it": 77, "ksp_rtol": 1e-3}, {"ksp_type": "gmres"}):
        prob, _ = mms.build(MPI.COMM_WORLD, 1, 8, 1, transient=True)
        ts = TimeIntegrator(prob, TimeSettings(t_end=0.1, dt=0.05, options=opts))
        ts.ts.setUp()
        rtol, _, _, max_it = ts.ts.getSNES().getKSP().getTolerances()
        seen.append((max_it, rtol))
        ts.destroy()
        left = PETSc.Options().getAll()
        assert "ksp_max_it" not in left and "ksp_rtol" not in left and "ksp_type" not in left
    assert seen[0] == (77, 1e-3)
    assert seen[1] == (10000, 1e-5)              # PETSc's defaults again


def test_a_flag_before_a_positional_path_does_not_take_it():
    ours, petsc = petsc_options.split_command_line(["restart", "-snes_monitor", ROOT, "--until", "2 h"])
    assert ours == ["restart", ROOT, "--until", "2 h"] and petsc == ["-snes_monitor"]


def test_ts_monitor_and_view_work_and_the_time_span_stays_the_configs(tmp_path):
    d = tmp_path / "r"
    r = run_cellmig("run", PAPER, "-o", str(d), "-q", *SHORT, "-ts_monitor", "-ts_view", "-ts_max_step_rejections", "3")
    assert r.returncode == 0, r.stderr
    assert "TS dt 60. time 600." in r.stdout                 # PETSc's monitor line of the 10th step
    assert "TS Object: 1 MPI process" in r.stdout and "maximum number of step rejections=3" in r.stdout
    r = run_cellmig("run", PAPER, "-o", str(tmp_path / "x"), "-q", *SHORT, "-ts_max_time", "60")
    assert r.returncode == 2 and "--set time.end=VALUE" in r.stderr and "Traceback" not in r.stderr
