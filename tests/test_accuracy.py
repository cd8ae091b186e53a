"""Error estimates of what a run reports, and runs that meet a requested accuracy.

Known answers first: Richardson's estimate is exact on an error of the form C hᵖ; then the
estimates of a real scene against a converged reference (within the factor 3 the estimate
promises), then the command."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from cellmig import accuracy
from cellmig.config import load_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
QUIET = ["output.fields=false", "output.figures=false"]


@pytest.mark.parametrize("p", [1.0, 1.5, 2.0, 3.0])
def test_richardson_is_exact_on_a_power_law(p):
    C, h = 0.37, 0.01
    err = [C * (h * 2 ** k) ** p for k in range(3)]          # errors of Q_h, Q_2h, Q_4h
    d12, d24 = err[1] - err[0], err[2] - err[1]
    e, order, asymptotic = accuracy.richardson(d12, d24, 0.5, 4.0)
    assert asymptotic and order == pytest.approx(p, rel=1e-12)
    assert e == pytest.approx(err[0], rel=1e-12)


def test_richardson_says_when_it_is_outside_the_asymptotic_range():
    e, order, asymptotic = accuracy.richardson(1e-3, 1.1e-3, 0.5, 4.0)   # no convergence seen
    assert not asymptotic and e == pytest.approx(1e-3 / (2 ** 0.5 - 1))
    assert accuracy.richardson(1e-14, 1e-13, 0.5, 4.0)[0] == 1e-14       # round-off: the difference itself


def test_companions_coarsen_what_can_be_coarsened():
    cfg, _ = load_config(None, ["domain.cells=48", "time.dt=150 s"])
    assert accuracy.coarsened_space(cfg, 4)["domain"]["cells"] == 12
    assert accuracy.coarsened_space(cfg, 5)["domain"]["cells"] == 10       # rounded
    assert accuracy.coarsened_space({"domain": {"type": "interval", "cells": 6}}, 4) is None   # too few
    assert accuracy.coarsened_time(cfg, 2)["time"]["dt"] == 300.0
    assert accuracy.coarsened_space({"domain": {"type": "rectangle", "cells": [40, 1]}}, 2)["domain"]["cells"] == [20, 1]


def test_estimates_of_the_gradient_strip_are_within_a_factor_3_of_the_true_errors():
    """P2 BDF2 on gradient_i.yaml (4 h) against a reference 4× finer in space and 8× in time
    (its own error ≈ 1/50 of the run's): every reported quantity's estimate is within a
    factor 3 of its true error. A wrong order (e.g. the nominal 2 in time where 1.5 is
    seen) or a missing part (space or time alone) fails it."""
    path = os.path.join(ROOT, "configs", "gradient_i.yaml")
    base = QUIET + ["time.end=4 h", "discretisation.degree=2", "time.method=bdf"]
    ref_cfg, _ = load_config(path, base + ["domain.cells=96", "time.dt=28.125 s"])
    cfg, _ = load_config(path, base + ["domain.cells=24", "time.dt=225 s"])
    ref = accuracy.sample(ref_cfg, MPI.COMM_SELF)
    est, main = accuracy.estimate(cfg, MPI.COMM_SELF)
    true = accuracy.difference(main, ref, accuracy.scales(ref))
    for q in accuracy.QUANTITIES:
        e = est["quantities"][q]["total"]
        if true[q] < 1e-9:          # the centroid of a symmetric scene: round-off both
            continue
        assert true[q] / 3 <= e <= 3 * true[q], (q, e, true[q])
    assert est["largest"] > 1e-5          # the run is coarse: a real error, not round-off


def cellmig(*args):
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "cellmig.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_run_with_an_accuracy_meets_it_keeps_what_is_given_and_reports_the_error(tmp_path):
    d = tmp_path / "r"
    r = cellmig("run", "-o", str(d), "--accuracy", "3e-3", "--set", "time.end=2 h", "--set", "domain.cells=48",
                *[x for s in QUIET for x in ("--set", s)])
    assert r.returncode == 0, r.stderr
    info = json.loads((d / "run.json").read_text())
    e = info["error_estimate"]
    assert e["target"] == 3e-3 and e["meets_target"] is True and e["largest"] <= 3e-3
    assert set(e["quantities"]) == set(accuracy.QUANTITIES)
    assert all(v["space"] is not None and v["time"] is not None for v in e["quantities"].values())
    resolved = (d / "config.resolved.yaml").read_text()
    assert "cells: 48" in resolved and "degree: 2" in resolved     # the mesh given: kept; the degree chosen
    assert any(l.startswith("estimated relative error") for l in r.stdout.splitlines()[-4:])


def test_a_fixed_discretisation_that_misses_the_target_is_a_warning(tmp_path):
    d = tmp_path / "r"
    r = cellmig("run", "-o", str(d), "-q", "--accuracy", "1e-5", "--set", "time.end=1 h", "--set", "domain.cells=40",
                "--set", "discretisation.degree=1", "--set", "time.dt=300 s", "--set", "time.method=beuler",
                *[x for s in QUIET for x in ("--set", s)])
    assert r.returncode == 0, r.stderr
    info = json.loads((d / "run.json").read_text())
    assert info["error_estimate"]["meets_target"] is False
    assert any("exceeds the target" in w for w in info["warnings"])


@pytest.mark.mpi
def test_the_estimate_on_two_ranks_is_the_serial_one(comm):
    cfg, _ = load_config(None, QUIET + ["time.end=1 h", "domain.cells=32", "discretisation.degree=2",
                                        "time.method=bdf", "time.dt=112.5 s"])
    par, _ = accuracy.estimate(cfg, comm)
    ser, _ = accuracy.estimate(cfg, MPI.COMM_SELF)
    for q in accuracy.QUANTITIES:
        for part in ("space", "time"):
            assert par["quantities"][q][part] == pytest.approx(ser["quantities"][q][part], rel=1e-6, abs=1e-13), (q, part)
