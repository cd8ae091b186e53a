"""The default scene (`cellmig run` without a config) asks for an accuracy of 1e-3; the
paper's scheme is configs/homogeneous_paper_scheme.yaml, equal bit for bit to the schema's
defaults; the graded start and the run sampled as it steps (the estimate's main run)."""
import json
import os

import numpy as np
import pytest
from conftest import run_cellmig
from mpi4py import MPI

from cellmig import accuracy
from cellmig.app import accuracy_runs
from cellmig.config import load_config
from cellmig.model.simulation import graded_start

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER = os.path.join(ROOT, "configs", "homogeneous_paper_scheme.yaml")
QUIET = ["--set", "output.fields=false", "--set", "output.figures=false"]



def test_the_default_scene_asks_for_1e_3_and_the_paper_config_for_nothing():
    cfg, _ = load_config(None)
    assert cfg["accuracy"]["target"] == accuracy.DEFAULT_SCENE_TARGET == 1e-3
    assert load_config(None, ["accuracy.target=1e-4"])[0]["accuracy"]["target"] == 1e-4
    assert load_config(None, ["accuracy.target=null"])[0]["accuracy"]["target"] is None
    paper, _ = load_config(PAPER)
    assert paper["accuracy"]["target"] is None
    # the paper's scheme, written out: P1, 250 cells, dt 60 s, backward Euler
    assert (paper["discretisation"]["degree"], paper["domain"]["cells"], paper["time"]["dt"],
            paper["time"]["method"]) == (1, 250, 60.0, "beuler")
    # ... and the rest is the default scene's (the schema's defaults)
    plain, _ = load_config(None, ["accuracy.target=null"])
    assert paper == plain


def test_the_paper_config_gives_the_former_default_run_bit_for_bit(tmp_path):
    """The schema's defaults are the former default run (P1, 250 cells, dt 60 s, BE): the
    paper config must give the same files, byte for byte (30 min; estimate off)."""
    short = ["--set", "time.end=30 min", "--set", "accuracy.estimate=false", *QUIET]
    a, b = tmp_path / "paper", tmp_path / "plain"
    assert run_cellmig("run", PAPER, "-o", str(a), "-q", *short).returncode == 0
    assert run_cellmig("run", "-o", str(b), "-q", "--set", "accuracy.target=null", *short).returncode == 0
    for f in ("history.csv", "profile.csv"):
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    fa, fb = np.load(a / "final_cells.npz"), np.load(b / "final_cells.npz")
    assert fa.files == fb.files and all(np.array_equal(fa[k], fb[k]) for k in fa.files)


def test_cellmig_run_without_a_config_meets_the_default_accuracy(tmp_path):
    d = tmp_path / "r"
    r = run_cellmig("run", "-o", str(d), *QUIET)        # the whole default scene, 8 h (≈ 3 s)
    assert r.returncode == 0, r.stderr
    e = json.loads((d / "run.json").read_text())["error_estimate"]
    assert e["target"] == 1e-3 and e["meets_target"] is True and 1e-6 < e["largest"] <= 1e-3
    resolved = (d / "config.resolved.yaml").read_text()
    assert "degree: 2" in resolved and "method: bdf" in resolved and "order: 3" in resolved
    assert "grading: 2.0" in resolved
    assert len(e["rounds"]) == 1              # the a-priori start met it: no second round
    assert "accuracy: chose P2" in r.stdout


def test_a_graded_start_is_nested_and_ends_on_its_span():
    tc = {"grading": 2.0, "grading_span": 900.0, "dt": 56.25, "end": 7200.0}
    fine = graded_start(tc, 0.0, 7200.0)
    m = round(2.0 * 900.0 / 56.25)            # 32 graded steps
    assert len(fine) == m and fine[-1] == 900.0
    assert fine[0] == pytest.approx(900.0 / m ** 2)
    assert fine[-1] - fine[-2] == pytest.approx(56.25, rel=0.05)    # the last graded step ≈ dt
    coarse = graded_start(dict(tc, dt=2 * 56.25), 0.0, 7200.0)
    assert coarse == pytest.approx(fine[1::2], rel=1e-14)           # dt × 2: every second time
    assert graded_start(dict(tc, grading=1.0), 0.0, 7200.0) == []
    assert graded_start(tc, 300.0, 7200.0) == [t for t in fine if t > 300.0]   # a restart continues them


def test_the_run_sampled_as_it_steps_is_the_sampled_run():
    """accuracy_runs.RunSampler (the run with outputs as the estimate's main run) takes
    the values `sample` takes from a run of its own."""
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(None, ["time.end=1 h", "domain.cells=24", "discretisation.degree=2", "time.method=bdf",
                                "time.order=3", "time.grading=2", "time.grading_span=450 s", "time.dt=28.125 s",
                                "output.fields=false", "output.figures=false"])
    ref = accuracy_runs.sample(cfg, MPI.COMM_SELF)
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    taker = accuracy_runs.RunSampler(sim, 3600.0)
    info = sim.run(on_step=taker.take)          # no stops: the run's own steps hit the report times
    got = taker.result(sim, MPI.COMM_SELF, info["wall"], info["steps"])
    sim.destroy()
    assert got is not None and got["steps"] == ref["steps"]
    for q in accuracy.QUANTITIES:
        np.testing.assert_allclose(got[q], ref[q], rtol=1e-9, atol=1e-9 * np.abs(ref[q]).max())
