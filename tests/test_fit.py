"""cellmig fit: sensitivities against central differences of whole runs, recovery of known
parameters from synthetic data with seeded noise, the data file's errors, the command.

Coarse strips and a small membrane, a few steps: each test takes about a second or two.
"""
import json
import os

import numpy as np
import pytest

from cellmig.config import load_config
from cellmig.fit import data
from cellmig.fit.fitting import fit
from cellmig.fit.observables import Observer
from cellmig.fit.parameters import parse_free, with_values
from cellmig.fit.sensitivity import NotDifferentiable, check_differentiable, run_with_sensitivities
from conftest import ENV, run_cellmig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COLS = ["x_min", "x_max", "x_centroid", "sigma_xx_max"]
TIGHT = ["solver.snes_rtol=1e-13", "solver.snes_atol=1e-13"]
STRIP = ["domain.cells=20", "time.end=1 h", "time.dt=300 s", "model.traction.xi=8 Pa"]
MEMBRANE = ["domain.cells=[10, 2]", "time.end=1200 s", "time.dt=300 s",
            "model.substrate={type: linear, E0: 20 kPa, gradient: 57.5 kPa/mm}", "model.traction.xi=8 Pa",
            "model.flow_rule.gamma=1e-5 um/(kPa*s)"]
KEYS = ["model.flow_rule.gamma", "model.traction.xi", "model.flow_rule.kappa"]
THETA = [1e-5, 0.008, 0.3]


def _cfg(path, sets):
    return load_config(os.path.join(ROOT, path), sets)[0]


def _check_against_central_differences(cfg, times, keys=KEYS, theta=THETA, rel=1e-4):
    v, d, info = run_with_sensitivities(cfg, keys, theta, times, COLS, scales=theta)
    assert info["sensitivity_solves"] == info["steps"] * len(keys)
    worst = 0.0
    for j in range(len(keys)):
        h = rel * theta[j]
        up, dn = list(theta), list(theta)
        up[j] += h
        dn[j] -= h
        vp = run_with_sensitivities(with_values(cfg, keys, up), [], [], times, COLS)[0]
        vm = run_with_sensitivities(with_values(cfg, keys, dn), [], [], times, COLS)[0]
        fd = (vp - vm) / (2 * h)
        assert np.all(np.abs(fd) > 0), (keys[j], fd)       # every observable moves: the check means something
        err = np.abs(d[:, :, j] - fd) / np.abs(fd)
        worst = max(worst, float(err.max()))
        assert err.max() <= 1e-5, (keys[j], err)
    return worst


def test_strip_sensitivities_match_central_differences():
    cfg = _cfg("configs/gradient_i.yaml", STRIP + TIGHT)
    _check_against_central_differences(cfg, [600.0, 1234.0, 3600.0])


def test_sensitivities_are_exact_when_newton_keeps_an_older_jacobian():
    """A run whose Newton keeps its Jacobian across iterations and steps (PETSc's lag here;
    cellmig's own reuse in 3D direct solves, the lag of the iterative default): the
    sensitivities back-substitute with the Jacobian at the converged state, not with the one
    the step's KSP happens to hold."""
    cfg = _cfg("configs/gradient_i.yaml", STRIP + TIGHT + [
        "solver.petsc_options={snes_lag_jacobian: 3, snes_lag_jacobian_persists: true}"])
    _check_against_central_differences(cfg, [600.0, 1234.0, 3600.0])


def test_membrane_sensitivities_match_central_differences():
    cfg = _cfg("configs/membrane_strip.yaml", MEMBRANE + TIGHT)
    _check_against_central_differences(cfg, [600.0, 1000.0, 1200.0])


def test_observables_are_history_columns():
    """The fitted values are history.csv's (diagnostics.summary) at the same state."""
    from cellmig.model.simulation import Simulation
    for path, sets in (("configs/gradient_i.yaml", STRIP), ("configs/membrane_strip.yaml", MEMBRANE)):
        sim = Simulation(_cfg(path, sets), None)
        sim.run(t_end=900.0)
        U = sim.local_solution()
        obs = Observer(sim, COLS)
        got = obs.values(U, obs.locate(U))
        want = sim.summary(U)
        assert np.allclose(got, [want[c] for c in COLS], rtol=1e-13, atol=1e-12), (got, want)
        sim.destroy()


def _synthetic(cfg, keys, truth, times, cols, sd, seed):
    v = run_with_sensitivities(with_values(cfg, keys, truth), [], [], times, cols)[0]
    rng = np.random.default_rng(seed)
    return v + sd * rng.standard_normal(v.shape)


def _fit(tmp_path, cfg, free_specs, truth, cols, sd, seed, times=None):
    times = np.arange(1, 9) * 900.0 if times is None else times
    keys = [f.split("=")[0] for f in free_specs]
    vals = _synthetic(cfg, keys, truth, times, cols, sd, seed)
    path = tmp_path / "data.csv"
    data.write(str(path), times, cols, vals, np.broadcast_to(sd, vals.shape), time_unit="h")
    obs = data.read(str(path), cfg["time"]["end"])
    free = [parse_free(cfg, f) for f in free_specs]
    rec = fit(cfg, free, obs)
    assert rec["optimiser"]["success"], rec["optimiser"]
    for k, t in zip(keys, truth):
        p = rec["parameters"][k]
        assert abs(p["value"] - t) <= 2 * p["stderr"], (k, p, t)
        assert p["stderr"] < 0.2 * t          # the data determine it: a recovery that means something
    return rec


FIT = ["domain.cells=20", "time.end=2 h", "time.dt=300 s"]


def test_recovers_gamma_alone(tmp_path):
    cfg = _cfg("configs/gradient_i.yaml", FIT + ["model.flow_rule.gamma=2e-5 um/(kPa*s)"])
    rec = _fit(tmp_path, cfg, ["model.flow_rule.gamma"], [1e-5], ["x_min", "x_max"], np.array([0.2, 0.2]), 3)
    assert rec["model_runs"] <= 10           # the cost of a one-parameter fit (benchmarks/studies/fit_recovery.py: time)


def test_recovers_xi_alone(tmp_path):
    cfg = _cfg("configs/gradient_ii.yaml", FIT + ["model.traction.xi=4 Pa"])
    rec = _fit(tmp_path, cfg, ["model.traction.xi"], [0.008], ["x_min", "x_max", "sigma_xx_max"],
               np.array([0.2, 0.2, 0.01]), 4)
    assert rec["model_runs"] <= 10


def test_recovers_gamma_xi_kappa_together(tmp_path):
    cfg = _cfg("configs/gradient_i.yaml", FIT + ["model.flow_rule.gamma=1.5e-5 um/(kPa*s)", "model.traction.xi=6 Pa",
                                                 "model.flow_rule.kappa=0.4 um^2/s"])
    rec = _fit(tmp_path, cfg, KEYS, THETA, COLS, np.array([0.1, 0.1, 0.05, 0.005]), 5)
    C = np.array(rec["correlations"])
    assert np.allclose(np.diag(C), 1.0)
    assert not rec["warnings"]


def test_not_identifiable_is_warned(tmp_path):
    """xi and E_ref enter the model only as xi/E_ref (f = f_ref + xi E_s/E_ref): one combination,
    and the fit says so."""
    cfg = _cfg("configs/gradient_ii.yaml", ["domain.cells=10", "time.end=1 h", "time.dt=600 s"])
    times = np.arange(1, 7) * 600.0
    vals = _synthetic(cfg, [], [], times, ["x_max"], 0.0, 0)
    path = tmp_path / "d.csv"
    data.write(str(path), times, ["x_max"], vals, np.full_like(vals, 0.1))
    obs = data.read(str(path), cfg["time"]["end"])
    free = [parse_free(cfg, k) for k in ("model.traction.xi", "model.traction.E_ref")]
    rec = fit(cfg, free, obs)
    assert any("not separately identifiable" in w or "singular" in w for w in rec["warnings"]), rec["warnings"]


@pytest.mark.parametrize("text, line, what", [
    ("t [h],x_maxx\n1,300\n", 1, "unknown column 'x_maxx'; did you mean 'x_max'?"),
    ("t [h],x_max\n1,300\n0.5,301\n", 3, "is not after the previous time"),
    ("t [h],x_max\n1,nan\n", 2, "is not a finite number"),
    ("t [h],x_max\n1,300\n9,310\n", 3, "is outside the run [0, 28800] s"),
    ("t [h],x_max [kPa]\n1,300\n", 1, "column 'x_max': unit [kPa]"),
    ("t [h],x_max\n1,300,4\n", 2, "3 values, but the header has 2 columns"),
    ("t [h],x_max,x_max_sd\n1,300,0\n", 2, "a standard deviation must be positive"),
    ("x_max\n300\n", 1, "no column `t`"),
])
def test_data_errors_name_file_and_line(tmp_path, text, line, what):
    p = tmp_path / "obs.csv"
    p.write_text(text)
    with pytest.raises(data.DataError) as e:
        data.read(str(p), 28800.0)
    assert str(e.value).startswith(f"{p}:{line}: "), str(e.value)
    assert what in str(e.value)


def test_data_units_in_header(tmp_path):
    p = tmp_path / "obs.csv"
    p.write_text("# a comment\nt [min],x_max [mm],x_max_sd [um],sigma_xx_max [Pa]\n30,0.3,2,\n60,0.31,2,800\n")
    obs = data.read(str(p), 28800.0)
    assert obs.times.tolist() == [1800.0, 3600.0]
    assert np.allclose(obs.values[:, 0], [300.0, 310.0]) and np.allclose(obs.sd[:, 0], 2.0)
    assert np.isnan(obs.values[0, 1]) and obs.values[1, 1] == pytest.approx(0.8)
    assert obs.count == 3


def test_adaptive_and_other_schemes_are_refused():
    with pytest.raises(NotDifferentiable, match="adaptive steps make the fitted quantities jump"):
        check_differentiable(_cfg("configs/gradient_i.yaml", ["time.adaptive=true"]))
    with pytest.raises(NotDifferentiable, match="fixed-step backward Euler only"):
        check_differentiable(_cfg("configs/gradient_i.yaml", ["time.method=bdf"]))


CLI_ENV = ENV
CLI_FIT = ["fit", os.path.join(ROOT, "configs/gradient_i.yaml")]


def _edge_data(tmp_path, sets):
    """Synthetic edge data (x_min, x_max every 10 min for 1 h, sd 0.1 um) of gradient_i with `sets`."""
    cfg = _cfg("configs/gradient_i.yaml", sets)
    times = np.arange(1, 7) * 600.0
    vals = _synthetic(cfg, [], [], times, ["x_min", "x_max"], np.array([0.1, 0.1]), 7)
    d = tmp_path / "d.csv"
    data.write(str(d), times, ["x_min", "x_max"], vals, np.full_like(vals, 0.1), time_unit="h")
    return d


def test_cli_fit(tmp_path):
    """The command end to end: fit.json, the figure, the best run's folder; and exit 2 with
    file:line for bad data."""
    sets = ["domain.cells=12", "time.end=1 h", "time.dt=600 s", "output.fields=false", "output.figures=false"]
    d = _edge_data(tmp_path, sets)
    env, base = CLI_ENV, CLI_FIT
    sargs = sum((["--set", s] for s in sets), [])
    out = tmp_path / "fit"
    r = run_cellmig(*base, *sargs, "--set", "model.flow_rule.gamma=2e-5 um/(kPa*s)", "--data", d,
                    "--free", "model.flow_rule.gamma=1e-7 um/(kPa*s)..1e-3 um/(kPa*s)", "-o", out, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rec = json.load(open(out / "fit.json"))
    g = rec["parameters"]["model.flow_rule.gamma"]
    assert g["unit"] == "um/(kPa*s)" and abs(g["value"] - 1e-5) <= 2 * g["stderr"]
    assert g["bounds"] == [1e-7, 1e-3] and g["scaling"] == "log"
    assert rec["model_runs"] >= 2 and rec["sensitivity_solves"] == rec["model_runs"] * 6
    assert (out / "fit.png").stat().st_size > 5000
    assert json.load(open(out / "best_run" / "run.json"))["status"] == "completed"
    bad = tmp_path / "bad.csv"
    bad.write_text("t [h],x_max\n0.5,300\n0.25,301\n")
    r = run_cellmig(*base, *sargs, "--data", bad, "--free", "model.flow_rule.gamma", env=env, timeout=120)
    assert r.returncode == 2 and f"{bad}:3: t = 0.25 is not after the previous time" in r.stderr, r.stderr


@pytest.mark.mpi
def test_sensitivities_on_two_ranks_match_one(comm):
    """The sensitivities are collective: on 2 ranks they equal a one-rank run's (every rank
    also runs the scene alone on COMM_SELF for the reference)."""
    from mpi4py import MPI
    cfg = _cfg("configs/gradient_i.yaml", STRIP)
    times = [600.0, 1234.0, 3600.0]
    v, d, _ = run_with_sensitivities(cfg, KEYS, THETA, times, COLS, scales=THETA, comm=comm)
    v1, d1, _ = run_with_sensitivities(cfg, KEYS, THETA, times, COLS, scales=THETA, comm=MPI.COMM_SELF)
    assert np.allclose(v, v1, rtol=1e-8, atol=1e-9)
    assert np.allclose(d, d1, rtol=1e-6, atol=1e-9 * np.abs(d1).max())


def test_assembler_matrices_made_twice_are_the_same():
    """petsc4py's setPreallocationCOOLocal maps the index arrays it is given to global indices
    in place: a second Assembler.create_matrix() (the fit's extra matrices) was wrong before
    create_matrix passed copies."""
    from petsc4py import PETSc

    from cellmig.model.simulation import Simulation
    sim = Simulation(_cfg("configs/gradient_i.yaml", ["domain.cells=4"]), None)
    a = sim.problem.assembler
    U = sim.local_solution() + 0.01
    v = a.jacobian_values(0.0, U, 0 * U, 1.0)
    mats = [sim.problem.J, a.create_matrix(), a.create_matrix()]
    for M in mats:
        M.setValuesCOO(v, addv=PETSc.InsertMode.INSERT_VALUES)
        M.assemble()
    assert (mats[1] - mats[0]).norm() == 0.0 and (mats[2] - mats[0]).norm() == 0.0
    for M in mats[1:]:
        M.destroy()
    sim.destroy()


def test_profile_sensitivities_match_central_differences():
    """σ_xx at fixed current positions along the strip (the interpolant between cell centres)."""
    cfg = _cfg("configs/gradient_i.yaml", STRIP + TIGHT)
    px = np.linspace(-240.0, 240.0, 7)
    times = [1800.0, 3600.0]
    v, d, _ = run_with_sensitivities(cfg, KEYS, THETA, times, [], scales=THETA, profile_x=px)
    assert v.shape == (2, 7) and np.all(v > 0.5)
    for j in range(len(KEYS)):
        h = 1e-4 * THETA[j]
        up, dn = list(THETA), list(THETA)
        up[j] += h
        dn[j] -= h
        fd = (run_with_sensitivities(with_values(cfg, KEYS, up), [], [], times, [], profile_x=px)[0]
              - run_with_sensitivities(with_values(cfg, KEYS, dn), [], [], times, [], profile_x=px)[0]) / (2 * h)
        assert np.max(np.abs(d[:, :, j] - fd) / np.abs(fd)) <= 1e-5, KEYS[j]


def test_recovers_xi_from_stress_profiles(tmp_path):
    """Hypothesis (ii) skews σ_xx towards the stiff edge: ξ from profiles at 1 h and 2 h."""
    cfg = _cfg("configs/gradient_ii.yaml", FIT + ["model.traction.xi=4 Pa"])
    times = np.array([3600.0, 7200.0])
    xs = [np.linspace(-250.0, 260.0, 11), np.linspace(-260.0, 280.0, 11)]
    clean = [run_with_sensitivities(with_values(cfg, ["model.traction.xi"], [0.008]), [], [], [t], [],
                                    profile_x=x)[0][0] for t, x in zip(times, xs)]
    rng = np.random.default_rng(11)
    noisy = [c + 0.02 * rng.standard_normal(c.shape) for c in clean]
    path = tmp_path / "prof.csv"
    data.write_profiles(str(path), times, xs, noisy, [np.full(11, 0.02)] * 2, time_unit="h")
    obs = data.read(str(path), cfg["time"]["end"])
    assert obs.count == 22 and len(obs.profile_x) == 22 and obs.columns == []
    rec = fit(cfg, [parse_free(cfg, "model.traction.xi")], obs)
    p = rec["parameters"]["model.traction.xi"]
    assert abs(p["value"] - 0.008) <= 2 * p["stderr"] and p["stderr"] < 0.1 * 0.008, p
    assert len(rec["model_at_data"]) == 22
    bad = tmp_path / "bad.csv"
    bad.write_text("t [h],x [um],sigma_xx [kPa]\n1,10,1.0\n1,5,1.1\n")
    with pytest.raises(data.DataError, match=f"{bad}:3: .*by increasing x within a time"):
        data.read(str(bad), 28800.0)


def test_fit_starts_and_gradient_check_run_on_workers_and_match_serial(tmp_path):
    """--starts 3 --check-gradient -j 2: the independent evaluations (3 fits from spread
    starts, 2 central-difference runs) on 2 local worker processes give the serial result;
    the gradient check agrees with the sensitivities to 1e-5 and the best start is kept."""
    sets = ["domain.cells=12", "time.end=1 h", "time.dt=600 s", "output.fields=false", "output.figures=false",
            "solver.snes_rtol=1e-13", "solver.snes_atol=1e-13"]
    d = _edge_data(tmp_path, sets)
    env, base = CLI_ENV, CLI_FIT
    args = sum((["--set", s] for s in sets), []) + [
        "--data", str(d), "--free", "model.flow_rule.gamma=1e-7 um/(kPa*s)..1e-3 um/(kPa*s)",
        "--starts", "3", "--check-gradient"]
    recs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"fit{jobs}"
        r = run_cellmig(*base, *args, "-j", jobs, "-o", out, env=env)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        recs.append(json.load(open(out / "fit.json")))
    ser, par = recs
    assert len(ser["starts"]) == 3 and ser["starts"] == par["starts"]
    g = ser["parameters"]["model.flow_rule.gamma"]
    assert g["value"] == par["parameters"]["model.flow_rule.gamma"]["value"]
    assert ser["chi2"] == min(s["chi2"] for s in ser["starts"])
    assert len({f'{list(s["start"].values())[0]:.10g}' for s in ser["starts"]}) == 3     # spread starts
    assert ser["gradient_check"]["ok"] and ser["gradient_check"]["largest"] <= 1e-5
    assert ser["gradient_check"]["largest"] == pytest.approx(par["gradient_check"]["largest"], rel=1e-6, abs=1e-12)
