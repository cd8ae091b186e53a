"""cellmig-lab: each type's tangents, a known answer each, and its scenes through `cellmig run`."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from cellmig.model.checking import assert_type_tangents
from cellmig.config import load_config
from cellmig.model.simulation import Simulation

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = sorted(f for f in os.listdir(os.path.join(HERE, "configs")) if f.endswith(".yaml"))
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")


@pytest.mark.parametrize("name", ["maxwell_neo_hookean", "active_tension", "relaxation", "saturating"])
def test_tangents(name):
    report = assert_type_tangents(name)
    assert report.count("ok") >= 12


def test_types_come_from_this_package():
    from cellmig.registries import FLOW_RULES, MATERIALS, TRACTIONS
    assert MATERIALS.entry("maxwell_neo_hookean").source == "cellmig-lab"
    assert MATERIALS.entry("active_tension").source == "cellmig-lab"
    assert FLOW_RULES.entry("relaxation").source == "cellmig-lab"
    assert TRACTIONS.entry("saturating").source == "cellmig-lab"


def test_relaxation_steady_boundary_layer():
    """p = sinh(x/ℓ)/sinh(L/ℓ), ℓ = √(κτ), on the fixed interval [−L, L] with p(±L) = ±1."""
    cfg, _ = load_config(None, ["model.mechanics=false", "model.flow_rule.type=relaxation",
                                "model.flow_rule.tau=10 min", "discretisation.degree=2", "domain.cells=200"])
    sim = Simulation(cfg, None)
    X = sim.problem.solve_steady()
    x, p = sim.layout.owned_node_values("p", sim.problem.local_solution(X, 0.0))
    ell, L = np.sqrt(0.3 * 600.0), 250.0
    exact = np.sinh(x[:, 0] / ell) / np.sinh(L / ell)
    assert np.abs(p[:, 0] - exact).max() < 1e-5


def test_maxwell_stress_relaxes_under_a_held_stretch():
    """Ȧ = (C − A)/τ at a held stretch: A_xx(t) = C_xx + (1 − C_xx) e^{−t/τ}; backward Euler
    gives C_xx + (1 − C_xx)(1 + Δt/τ)^{−n} exactly, and the branch stress decays to zero."""
    from cellmig_lab.maxwell import MaxwellNeoHookean
    lam, tau, dt, mu, mu_v = 1.4, 100.0, 1.0, 2.5, 4.0
    law = MaxwellNeoHookean(mu, mu_v, tau)
    F = np.diag([lam, 1.0, 1.0 / lam])[None]
    internal = {"visc_A": np.zeros((1, 3, 3))}
    a_xx, p_xx = [], []
    for n in range(1, 501):
        r = law.evaluate(F, False, internal, dt)
        internal = r.new_internal
        a_xx.append(1 + internal["visc_A"][0, 0, 0])
        p_xx.append(r.P[0, 0, 0])
    n = np.arange(1, 501)
    C = lam ** 2
    assert np.allclose(a_xx, C + (1 - C) * (1 + dt / tau) ** (-n), rtol=1e-13)
    cont = C + (1 - C) * np.exp(-n * dt / tau)
    assert np.abs(np.array(a_xx) - cont).max() < 0.01 * abs(C - 1)           # O(Δt/τ) from the exact ODE
    # the branch stress μ_v λ / A_xx relaxes from μ_v/λ·λ² … to μ_v/λ (zero net, after Π)
    branch = np.array(p_xx) - mu * lam
    assert np.isclose(branch[-1], mu_v * lam / C, rtol=1e-2)


def test_saturating_law_translates_at_its_speed():
    """Uniform p0 on a uniform substrate: rigid translation at f_max E/(E + E_half) p0/ζ."""
    from cellmig.core import mesh as meshes
    from cellmig.core.fields import DirichletBC, Field, FieldLayout
    from cellmig.core.problem import Problem
    from cellmig.core.timestepping import TimeIntegrator, TimeSettings
    from cellmig.materials.neohookean import NeoHookean
    from cellmig.physics.flow_rules import DiffusionDurotaxis
    from cellmig.physics.reductions import Strip
    from cellmig.physics.substrates import Uniform
    from cellmig.physics.terms import Friction, Momentum, Propulsion
    from cellmig_lab.saturating import Saturating
    from petsc4py import PETSc
    p0, E = 0.5, 30.0
    law = Saturating(zeta=1.0, f_max=0.4, E_half=10.0)
    mesh = meshes.interval(MPI.COMM_WORLD, 40, -250.0, 250.0)
    lay = FieldLayout(mesh, [Field("u", 1, 1), Field("p", 1, 1)], [DirichletBC("p", r, p0) for r in ("left", "right")])
    red, sub = Strip(), Uniform(E=E)
    prob = Problem(lay, [Momentum(red, NeoHookean(2.5), 6.0), Friction(red, 1.0), Propulsion(red, law, sub)]
                   + DiffusionDurotaxis(kappa=0.3).terms(sub))
    X = prob.create_global()
    U0 = np.zeros(lay.nlocal)
    idx, _, _ = lay.field_slices_of_local("p")
    U0[idx] = p0
    lv = prob.dm.createLocalVec()
    lv.setArray(U0)
    prob.dm.localToGlobal(lv, X, addv=PETSc.InsertMode.INSERT)
    TimeIntegrator(prob, TimeSettings(t_end=1000.0, dt=100.0)).run(X)
    _, u = lay.owned_node_values("u", prob.local_solution(X, 1000.0))
    v = 0.4 * E / (E + 10.0) * p0 / 1.0
    assert np.abs(u[:, 0] - v * 1000.0).max() < 1e-9 * v * 1000.0


def _cellmig(*args, mpi=False):
    cmd = (["mpiexec", "-n", "2"] if mpi else []) + [sys.executable, "-m", "cellmig.cli"] + list(args)
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("ranks", [1, 2])
def test_scene_runs_with_cellmig_run(scene, ranks, tmp_path):
    d = tmp_path / "run"
    r = _cellmig("run", os.path.join(HERE, "configs", scene), "-o", str(d), "-q", "--set", "time.end=1 h",
                 mpi=ranks == 2)
    assert r.returncode == 0, r.stderr
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "completed" and info["mpi_size"] == ranks
    assert info["summary"]["disp_right"] > 10.0


def test_internal_variables_survive_a_restart(tmp_path):
    """A Maxwell run stopped at 30 min and restarted ends where an uninterrupted one does."""
    cfg = os.path.join(HERE, "configs", "maxwell_strip.yaml")
    full, part = tmp_path / "full", tmp_path / "part"
    assert _cellmig("run", cfg, "-o", str(full), "-q", "--set", "time.end=1 h").returncode == 0
    assert _cellmig("run", cfg, "-o", str(part), "-q", "--set", "time.end=30 min").returncode == 0
    r = _cellmig("restart", str(part), "--until", "1 h", "-q")
    assert r.returncode == 0, r.stderr
    a = json.loads((full / "run.json").read_text())["summary"]
    b = json.loads((part / "run.json").read_text())["summary"]
    assert abs(a["x_max"] - b["x_max"]) < 1e-9 * a["x_max"]
    assert abs(a["sigma_xx_max"] - b["sigma_xx_max"]) < 1e-9 * a["sigma_xx_max"]
