"""cellmig-axisym: installed through its entry point, its tangents, known answers, and the
island against a (coarse) membrane disc of the same radius."""
import os

import numpy as np
import pytest

from cellmig.model.checking import assert_type_tangents
from cellmig.config import load_config
from cellmig.model.simulation import Simulation

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ISLAND = os.path.join(HERE, "configs", "island_homogeneous.yaml")
DISC = os.path.join(HERE, "configs", "disc_homogeneous.yaml")


def test_type_comes_from_this_package():
    from cellmig.registries import REDUCTIONS
    assert REDUCTIONS.entry("axisymmetric").source == "cellmig-axisym"


def test_tangents():
    """Every term of the reduction (γ and ξ switched on, a radial stiffness gradient) against
    central differences: the radial Momentum, friction, propulsion, p rate, diffusion with
    its hoop term, durotaxis."""
    report = assert_type_tangents("axisymmetric")
    assert report.count("ok") == 6


def test_equibiaxial_stress_and_the_axis():
    """u = εR: λ_r = λ_θ = λ, neo-Hookean plane stress σ_rr = σ_θθ = μ (λ² − λ⁻⁴), also at
    R = 0 exactly, where λ_θ = (R + u)/R is 0/0 and regularity gives λ_r."""
    from cellmig.materials.neohookean import NeoHookean
    from cellmig_axisym.reduction import Axisymmetric, point_state
    mu, lam = 2.5, 1.3
    R = np.array([0.0, 1e-3, 10.0, 250.0])
    pts = point_state(R, (lam - 1) * R, np.full(4, lam - 1))
    red = Axisymmetric()
    sig = red.stress_at(NeoHookean(mu=mu), pts)
    expect = mu * (lam ** 2 - lam ** -4)
    assert np.abs(sig[:, 0, 0] - expect).max() < 1e-12 * expect
    assert np.abs(sig[:, 1, 1] - expect).max() < 1e-12 * expect
    assert np.allclose(red.measure_at(pts), lam ** 2, rtol=1e-14)
    assert np.allclose(red.weight(pts.X), 2 * np.pi * R, rtol=1e-14)


def test_steady_polarisation_needs_the_hoop_term():
    """Mechanics off, steady: κ (p'' + p'/R − p/R²) = 0, p(0) = 0, p(R0) = 1 has p = R/R0,
    which P1 holds, so the discrete solution is exact. Without the hoop term p/R² it would
    be p = 1 away from the axis (p'' + p'/R = 0 has no regular non-constant solution)."""
    cfg, _ = load_config(ISLAND, ["model.mechanics=false", "domain.cell_size=25 um"])
    sim = Simulation(cfg, None)
    X = sim.problem.solve_steady()
    x, p = sim.layout.owned_node_values("p", sim.problem.local_solution(X, 0.0))
    assert len(x) > 5
    assert np.abs(p[:, 0] - x[:, 0] / 250.0).max() < 1e-8


def _edge_and_centre(path, overrides):
    cfg, _ = load_config(path, overrides)
    sim = Simulation(cfg, None)
    sim.run()
    return sim.summary()["x_max"], sim


def test_island_agrees_with_a_coarse_membrane_disc():
    """1 h on a homogeneous substrate: the island (4 μm cells) and the membrane disc (20 μm
    cells, 1 s) spread by the same edge displacement within 5 % (measured: 29.47 and
    30.37 μm, 3.0 %: the coarse disc under-resolves the polarisation boundary layer; at
    10 and 5 μm it converges to the island, see benchmarks/island_vs_disc.py, which
    compares the edge radius at 1, 4, 8 h and σ_rr at the centre at full resolution)."""
    common = ["time.end=1 h", "output.fields=false"]
    r_i, _ = _edge_and_centre(ISLAND, common + ["domain.cell_size=4 um"])
    r_d, _ = _edge_and_centre(DISC, common + ["domain.cell_size=20 um"])
    print(f"\nedge radius after 1 h: island {r_i:.4f} um, disc {r_d:.4f} um")
    assert r_i - 250.0 > 25.0                           # it spread
    assert abs((r_i - 250.0) / (r_d - 250.0) - 1.0) < 0.05, (r_i, r_d)


def test_rejects_a_flow_rule_it_has_no_radial_form_of():
    from cellmig.model.parts import build_parts
    from cellmig.physics.flow_rules import DiffusionDurotaxis
    cfg, _ = load_config(ISLAND, [])
    parts = build_parts(cfg["model"])

    class Other(DiffusionDurotaxis):
        pass
    parts.flow = Other(kappa=0.3, gamma=0.0)
    with pytest.raises(ValueError, match="diffusion_durotaxis flow rule only"):
        parts.reduction.terms(parts)


def test_installs_from_its_folder_and_runs(tmp_path):
    """pip installs the package from this folder (into a fresh target, ahead of any installed
    copy); cellmig then finds the reduction by its entry point, checks it and runs a scene."""
    import subprocess
    import sys
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), HERE], check=True, capture_output=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))

    def cellmig(*args):
        return subprocess.run([sys.executable, "-m", "cellmig.cli", *args], env=env, capture_output=True, text=True,
                              cwd=tmp_path)
    where = subprocess.run([sys.executable, "-c", "import cellmig_axisym; print(cellmig_axisym.__file__)"],
                           env=env, capture_output=True, text=True, cwd=tmp_path).stdout
    assert where.startswith(str(target))
    check = cellmig("check", "axisymmetric")
    assert check.returncode == 0 and check.stdout.count("ok ") == 6, check.stdout + check.stderr
    out = tmp_path / "run"
    run = cellmig("run", ISLAND, "-o", str(out), "-q", "--set", "time.end=30 min", "--set", "domain.cell_size=10 um",
                  "--set", "output.fields=false", "--set", "output.figures=false")
    assert run.returncode == 0, run.stderr
    rows = (out / "history.csv").read_text().splitlines()
    assert len(rows) == 1 + 7 and float(rows[-1].split(",")[5]) > 255.0     # header, steps 0–6; x_max moved out
