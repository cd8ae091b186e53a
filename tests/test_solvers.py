"""The linear solver chosen by size (core/solvers.py): direct below a threshold, block-
preconditioned Krylov above; both give the same answer; 1, 2 and 3 ranks give the same answer;
Krylov iterations per Newton step do not grow with the mesh. Small meshes, the threshold
lowered through CELLMIG_DIRECT_MAX_DOFS (the switch itself, not its measured value)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
MEMBRANE = ("membrane_strip.yaml", ["domain.cells=[40, 4]", "time.dt=60 s", "time.end=180 s"])
SLAB = ("slab_strip.yaml", ["domain.cells=[10, 1, 1]", "time.dt=10 min", "time.end=20 min"])


def _sim(scene, sets, petsc_options=None, comm=None):
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.simulation import Simulation
    cfg, _ = load_config(os.path.join(CONFIGS, scene), sets + ["output.fields=false", "output.figures=false"])
    if petsc_options is not None:
        cfg.setdefault("solver", {})["petsc_options"] = petsc_options
    return Simulation(cfg, None, comm or MPI.COMM_WORLD)


def _run(scene, sets, petsc_options=None):
    sim = _sim(scene, sets, petsc_options)
    info = sim.run()
    out = {"X": sim.X.getArray().copy(), "info": info, "solver": sim.solver_info,
           "krylov": sim.krylov_iterations, "dofs": sim.layout.nglobal}
    sim.destroy()
    return out


def test_the_choice_switches_at_the_threshold(monkeypatch):
    from cellmig.core import solvers
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "1000")
    assert solvers.choose(1, 1000, False)[0] == "direct"
    assert solvers.choose(1, 1001, False)[0] == "iterative"
    assert solvers.choose(2, 1001, True)[0] == "iterative"
    assert solvers.choose(1, 1001, False)[1]["pc_type"] == "fieldsplit"
    assert solvers.choose(1, 1001, True)[1]["pc_fieldsplit_type"] == "schur"
    monkeypatch.delenv("CELLMIG_DIRECT_MAX_DOFS")
    # the measured defaults: in parallel the membrane switches earlier than in serial
    assert solvers.direct_max_dofs(False, 2) < solvers.direct_max_dofs(False, 1)
    assert solvers.choose(2, solvers.direct_max_dofs(False, 2) + 1, False)[0] == "iterative"
    assert solvers.choose(1, solvers.direct_max_dofs(False, 2) + 1, False)[0] == "direct"


def test_run_records_the_choice_and_the_config_overrides_it(monkeypatch):
    scene, sets = MEMBRANE[0], ["domain.cells=[10, 2]", "time.dt=60 s", "time.end=60 s"]
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "10")
    it = _run(scene, sets)
    assert it["solver"]["pc_type"] == "fieldsplit" and it["solver"]["ksp_type"] == "gmres"
    assert [s["pc_type"] for s in it["solver"]["sub"]] == ["gamg", "gamg"]
    assert it["solver"]["choice"]["default"] == "iterative" and not it["solver"]["choice"]["default_replaced"]
    assert it["krylov"] > it["info"]["newton"]
    user = _run(scene, sets, {"ksp_type": "preonly", "pc_type": "lu"})      # solver.petsc_options wins
    assert user["solver"]["pc_type"] == "lu" and user["solver"]["choice"]["default_replaced"]
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "1000000")
    d = _run(scene, sets)
    assert d["solver"]["pc_type"] == "lu" and d["solver"]["choice"]["default"] == "direct"


@pytest.mark.parametrize("scene,sets", [MEMBRANE, SLAB], ids=["membrane", "slab"])
def test_iterative_and_direct_agree(scene, sets, monkeypatch):
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "1000000000")
    d = _run(scene, sets)
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "0")
    it = _run(scene, sets)
    assert d["solver"]["pc_type"] == "lu" and it["solver"]["pc_type"] == "fieldsplit"
    scale = np.abs(d["X"]).max()
    # Newton stops at 1e-10 (absolute, the residual), the Krylov solve at 1e-9 relative
    assert np.abs(it["X"] - d["X"]).max() <= 1e-8 * scale
    assert it["krylov"] > it["info"]["newton"]          # it was iterative


def test_krylov_iterations_do_not_grow_with_the_mesh(monkeypatch):
    """Membrane: N → 16 N unknowns and more (cells [40, 4] → [175, 18]: 640 → 12 600), iterations
    per Newton step ≤ 1.5× (measured 10.1 → 14.5; the growth flattens above: 14.5 at 12 600,
    15.6 at 2e5 — benchmarks/scaling.py)."""
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "0")
    per = []
    for cells in ("[40, 4]", "[175, 18]"):
        r = _run(MEMBRANE[0], [f"domain.cells={cells}", "time.dt=60 s", "time.end=120 s"])
        per.append((r["dofs"], r["krylov"] / r["info"]["newton"]))
    (n0, k0), (n1, k1) = per
    assert n1 / n0 >= 16
    assert k1 <= 1.5 * k0, per


# -- 1, 2 and 3 ranks ------------------------------------------------------------------------
def _worker(out):
    """Run the small membrane and slab iteratively; rank 0 writes the edges and the profile."""
    from mpi4py import MPI
    os.environ["CELLMIG_DIRECT_MAX_DOFS"] = "0"
    res = {}
    for name, (scene, sets) in (("membrane", MEMBRANE), ("slab", SLAB)):
        sim = _sim(scene, sets, comm=MPI.COMM_WORLD)
        sim.run()
        s = sim.summary()
        prof = sim.profile() if hasattr(sim, "profile") else None
        res[name] = {k: float(s[k]) for k in ("x_min", "x_max", "disp_left", "disp_right") if k in s}
        res[name]["pc"] = sim.solver_info["pc_type"]
        if prof is not None:
            res[name]["profile"] = np.asarray(prof).tolist()
        sim.destroy()
    if MPI.COMM_WORLD.rank == 0:
        with open(out, "w") as f:
            json.dump(res, f)


def test_one_two_three_ranks_agree(tmp_path):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1",
               PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("CELLMIG_DIRECT_MAX_DOFS", None)
    res = {}
    for n in (1, 2, 3):
        out = tmp_path / f"r{n}.json"
        cmd = ["mpiexec", "-n", str(n), sys.executable, "-m", "mpi4py", os.path.abspath(__file__),
               "--worker", str(out)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        res[n] = json.loads(out.read_text())
    for name in ("membrane", "slab"):
        ref = res[1][name]
        assert ref["pc"] == "fieldsplit"
        for n in (2, 3):
            got = res[n][name]
            for k in ("x_min", "x_max", "disp_left", "disp_right"):
                assert abs(got[k] - ref[k]) <= 1e-8 * max(abs(ref[k]), 1.0), (name, n, k, got[k], ref[k])


if __name__ == "__main__" and sys.argv[1:2] == ["--worker"]:
    _worker(sys.argv[2])
