"""run.json as a methods section cites it: solver, mesh, code, plugins, work done, time spent."""
import json
import os

import pytest

from test_plugins import fake_distribution
from conftest import PAPER, ROOT, run_cellmig

TINY = ["--set", "domain.cells=50", "--set", "output.figures=false", "--set", "output.every=5"]


def test_krylov_iterations_are_counted_for_cellmigs_bdf_stepper_too(tmp_path):
    """BDF steps with cellmig's BDFStepper (the TS is not stepped): its linear solves count."""
    d = tmp_path / "r"
    run_cellmig("run", PAPER, "-o", str(d), "-q", *TINY, "--set", "time.end=10 min", "--set", "time.method=bdf", check=True)
    info = json.loads((d / "run.json").read_text())
    assert info["solver"]["ts_type"] == "bdf"
    # preonly: one per Newton iteration, of accepted and rejected solves alike
    assert info["krylov_iterations"] >= info["newton_iterations"] > 0


def test_run_json_names_solver_mesh_code_and_time(tmp_path):
    d = tmp_path / "r"
    run_cellmig("run", PAPER, "-o", str(d), "-q", *TINY, "--set", "time.end=10 min", check=True)
    info = json.loads((d / "run.json").read_text())
    # the solver as PETSc set it up: a 200-unknown strip on 1 rank is PETSc's own LU
    assert info["solver"]["ksp_type"] == "preonly" and info["solver"]["pc_type"] == "lu"
    assert info["solver"]["factor_solver_type"] == "petsc"
    assert info["solver"]["ts_type"] == "beuler" and info["solver"]["snes_type"] == "newtonls"
    # preonly: one Krylov iteration per Newton iteration
    assert info["krylov_iterations"] == info["newton_iterations"] > 0
    m = info["mesh"]
    assert m["cells"] == 50 and m["dofs"] == {"u": 51, "p": 51} and m["unknowns"] == 100
    assert m["h_min"] == pytest.approx(10.0, rel=1e-12) and m["h_max"] == pytest.approx(10.0, rel=1e-12)
    assert m["generator"] == "cellmig (structured)"
    assert info["types"]["model.material"] == {"type": "neo_hookean", "module": "cellmig.materials.neohookean",
                                                "package": "cellmig", "version": info["cellmig"]}
    assert info["resolved_defaults"]["discretisation.quadrature_degree"] == 2
    assert info["resolved_defaults"]["time.dt_min"] == "6e-05 s"
    assert "quadrature_degree = 2" in (d / "config.resolved.yaml").read_text()
    t = info["timing"]
    for k in ("assembly_seconds", "linear_solve_seconds", "factorisation_seconds", "output_seconds",
              "time_stepping_seconds"):
        assert t[k] > 0, (k, t)
    inside = t["assembly_seconds"] + t["linear_solve_seconds"] + t["factorisation_seconds"]
    assert inside <= t["time_stepping_seconds"] * 1.01
    assert t["time_stepping_seconds"] <= info["wall_seconds"]


def test_two_ranks_record_mumps_and_the_gmsh_version(tmp_path):
    d = tmp_path / "r"
    run_cellmig("run", os.path.join(ROOT, "configs", "disc_gradient.yaml"), "-o", str(d), "-q",
            "--set", "domain.cell_size=50 um", "--set", "time.end=10 min", "--set", "output.figures=false", ranks=2, check=True)
    info = json.loads((d / "run.json").read_text())
    assert info["solver"]["factor_solver_type"] == "mumps" and info["mpi_size"] == 2
    import gmsh
    assert info["mesh"]["generator"] == f"gmsh {gmsh.__version__}"
    assert info["mesh"]["cells"] > 10 and info["mesh"]["h_min"] < info["mesh"]["h_max"]


def test_a_restart_adds_a_segment(tmp_path):
    d = tmp_path / "r"
    run_cellmig("run", PAPER, "-o", str(d), "-q", *TINY, "--set", "time.end=10 min", check=True)
    first = json.loads((d / "run.json").read_text())
    run_cellmig("restart", str(d), "--until", "20 min", "-q", check=True)
    info = json.loads((d / "run.json").read_text())
    segs = info["segments"]
    assert len(segs) == 2
    assert segs[0]["command"] == first["command"] and "restart" in segs[1]["command"]
    assert (segs[0]["t_from"], segs[0]["t"], segs[1]["t_from"], segs[1]["t"]) == (0.0, 600.0, 600.0, 1200.0)
    assert info["command"] == first["command"]
    assert info["wall_seconds"] == pytest.approx(segs[0]["wall_seconds"] + segs[1]["wall_seconds"], abs=2e-3)
    assert info["newton_iterations"] == segs[0]["newton_iterations"] + segs[1]["newton_iterations"]
    assert all(s["status"] == "completed" for s in segs)


def test_restart_without_the_plugin_names_its_package(tmp_path):
    env = fake_distribution(tmp_path, "soft-lab", """
        from cellmig.materials.neohookean import NeoHookean
        class Soft(NeoHookean):
            '''neo-Hookean under another name'''
        """, "[cellmig.materials]\nsoft_neo_hookean = soft_lab:Soft\n")
    env["PYTHONPATH"] = env["PYTHONPATH"] + os.pathsep + os.environ.get("PYTHONPATH", "")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("domain: {type: interval, cells: 20}\nmodel:\n  material: {type: soft_neo_hookean}\n"
                   "time: {end: 2 min}\noutput: {fields: false, figures: false}\n")
    d = tmp_path / "r"
    run_cellmig("run", str(cfg), "-o", str(d), "-q", env=env, check=True)
    info = json.loads((d / "run.json").read_text())
    assert info["types"]["model.material"]["package"] == "soft-lab"
    assert info["types"]["model.material"]["version"] == "1.0"
    r = run_cellmig("restart", d, "--until", "4 min", timeout=120)
    assert r.returncode == 2
    assert "model.material type 'soft_neo_hookean' came from the package soft-lab 1.0, which is not installed" in r.stderr, r.stderr


def test_run_json_mpi_string_is_the_library_version_without_nul(tmp_path):
    from mpi4py import MPI
    r = run_cellmig("run", PAPER, "-o", tmp_path / "r", "-q", "--set", "time.end=10 min", "--set", "output.figures=false",
                    timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert "\x00" not in info["mpi"]
    assert info["mpi"] == MPI.Get_library_version().replace("\x00", "").strip()
    assert info["mpi_standard"] == "{}.{}".format(*MPI.Get_version())
