"""Error estimates of what a run reports, and runs that meet a requested accuracy.

Known answers first: Richardson's estimate is exact on an error of the form C hᵖ; then the
estimates of a real scene against a converged reference (within the factor 3 the estimate
promises), then the command."""
import copy
import json
import os

import numpy as np
import pytest
from conftest import run_cellmig
from mpi4py import MPI

from cellmig import accuracy
from cellmig.accuracy import choice, companions
from cellmig.app import accuracy_runs
from cellmig.config import load_config, load_with_given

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


def _power_law_runs(cfg, A, B, p, q, n_points=21):
    """Sampled runs of a scene whose every quantity has the error A_k h^p_k f(t) + B_k dtᑫ g(t)
    (no cross term), for the run `cfg` and every companion `estimate` asks for, keyed as
    it keys them; the main run; and the exact values of every quantity."""
    t = np.arange(1, 9) * 3600.0
    X = np.linspace(-250, 250, n_points)
    f, g = 1.0 + t / 3e4, np.cos(t / 2e4)                # the parts' shapes in time differ
    fx, gx = np.sin(X / 90.0), 1.0 + X / 400.0

    def run(n, dt):
        h = 500.0 / n
        out = {"t": t, "profile_X": X, "wall": 0.0}
        for k, quant in enumerate(accuracy.QUANTITIES):
            base = 100.0 + 10.0 * k + (X / 50.0 if quant in accuracy.PROFILES else t / 3600.0)
            sh, st = (fx, gx) if quant in accuracy.PROFILES else (f, g)
            out[quant] = base + A[k] * h ** p[quant] * sh + B[k] * dt ** q * st
        return out

    n, dt = cfg["domain"]["cells"], cfg["time"]["dt"]
    runs = {}
    for m in (2 * n, n, n // 2, n // 4):
        for s in (dt / 2, dt, 2 * dt, 4 * dt):
            c = copy.deepcopy(cfg)
            c["domain"]["cells"], c["time"]["dt"] = m, s
            runs[accuracy.companion_key(c)] = run(m, s)
    exact = {quant: run(10 ** 9, 1e-9)[quant] for quant in accuracy.QUANTITIES}
    return runs, run(n, dt), exact


def estimate_of(cfg, runs, main=None, target=None):
    """The pure estimate of `cfg` from `runs` (every companion), with the dt/2 companion
    where finer_time asks for it."""
    plan = accuracy.plan(cfg)
    assert not accuracy.missing(plan, runs, predict=main is None)
    return accuracy.estimate(plan, runs, main, accuracy.finer_time(plan, runs, main, target))


def test_the_estimate_is_exact_on_power_laws_whose_parts_cancel():
    """Space and time errors of opposite signs (as on the strips, where their sum is up to
    5× smaller than the sum of their sizes): the signed parts added per report time give
    the main run's error exactly; the sum of the parts' sizes (the bound the choice aims
    at) is larger."""
    cfg, _ = load_config(None, QUIET + ["domain.cells=32", "discretisation.degree=2", "time.method=bdf",
                                        "time.order=3", "time.dt=225 s"])
    A = [2e-5, -3e-5, 1e-6, 4e-5, 1e-4, -2e-5]          # per quantity, h in μm
    B = [-1e-7, 2e-7, 3e-8, -1e-7, 1e-7, 5e-8]           # dt in s
    # each quantity at the highest order the estimate accepts for it (P2 on an interval:
    # 4 at the nodes, 3 for σ_xx max and u_x, 2 for the σ_xx profile)
    p, q = accuracy.nominal_orders(cfg)
    assert (p["disp_left"], p["sigma_xx_max"], p["profile_sigma_xx"], q) == (4.0, 3.0, 2.0, 3.0)
    runs, main, exact = _power_law_runs(cfg, A, B, p, q)
    est = estimate_of(cfg, runs, main)
    sc = accuracy.scales(main)
    true = {quant: accuracy.measure(quant, main[quant] - exact[quant], sc[quant]) for quant in accuracy.QUANTITIES}
    cancelled = 0
    for quant in accuracy.QUANTITIES:
        e = est["quantities"][quant]
        assert e["total"] == pytest.approx(true[quant], rel=1e-6), quant
        assert e["bound"] == pytest.approx(e["space"] + e["time"], rel=1e-12)
        cancelled += e["bound"] > 1.5 * e["total"]
    assert cancelled >= 2                    # the parts do cancel in this test
    assert est["largest"] == pytest.approx(max(true.values()), rel=1e-6)
    assert not est.get("time_refined")
    # the choice's prediction (no main run): exact too, relative to the 2 dt companion
    t2 = copy.deepcopy(cfg)
    t2["time"]["dt"] = 2 * cfg["time"]["dt"]
    sc2 = accuracy.scales(runs[accuracy.companion_key(t2)])
    pred = estimate_of(cfg, runs)
    for quant in accuracy.QUANTITIES:
        true2 = accuracy.measure(quant, main[quant] - exact[quant], sc2[quant])
        assert pred["quantities"][quant]["total"] == pytest.approx(true2, rel=1e-6), quant
    # a 4 dt companion that no longer converges (as soft_fast's 1800 s one): the time part
    # comes from (dt/2, dt, 2 dt) instead, exact again
    t4 = copy.deepcopy(cfg)
    t4["time"]["dt"] = 4 * cfg["time"]["dt"]
    r4 = runs[accuracy.companion_key(t4)]
    r2 = runs[accuracy.companion_key(t2)]
    for quant in accuracy.QUANTITIES:
        r4[quant] = r2[quant] + 0.5 * (r2[quant] - main[quant])
    est = estimate_of(cfg, runs, main)
    assert est["time_refined"]
    for quant in accuracy.QUANTITIES:
        assert est["quantities"][quant]["total"] == pytest.approx(true[quant], rel=1e-6), quant


def test_two_steps_per_report_interval_take_the_time_triple_around_the_run(monkeypatch):
    """At dt = interval/2 the 4 dt companion would miss the report times: the time part
    comes from (dt/2, dt, 2 dt) and the space companions step at dt, exact on power laws;
    the rounds (no main run) make the run itself as the triples' middle companion, and the
    estimate after the run takes it from there instead of running it again."""
    cfg, _ = load_config(None, QUIET + ["domain.cells=32", "discretisation.degree=2", "time.method=bdf",
                                        "time.order=3", "time.dt=1800 s"])
    assert accuracy.two_steps_per_interval(cfg) and not accuracy.two_steps_per_interval(
        load_config(None, QUIET + ["time.dt=900 s"])[0])
    A = [2e-5, -3e-5, 1e-6, 4e-5, 1e-4, -2e-5]
    B = [-1e-9, 2e-9, 3e-10, -1e-9, 1e-9, 5e-10]
    p, q = accuracy.nominal_orders(cfg)
    runs, main, exact = _power_law_runs(cfg, A, B, p, q)
    plan = accuracy.plan(cfg)
    assert ["run" if plan.is_run(c) else c["time"]["dt"] for c in plan.time] == [900.0, "run", 3600.0]
    assert ["run" if plan.is_run(c) else (c["domain"]["cells"], c["time"]["dt"]) for c in plan.space] == \
        [(64, 1800.0), "run", (16, 1800.0)]
    # the companions to run, derived from the triples: the run itself only where it is to be made
    assert [(c["domain"]["cells"], c["time"]["dt"]) for c in plan.companions()] == [(32, 3600.0), (32, 900.0),
                                                                                    (16, 1800.0), (64, 1800.0)]
    assert plan.companions(with_run=True)[0] is cfg
    sc = accuracy.scales(main)
    true = {quant: accuracy.measure(quant, main[quant] - exact[quant], sc[quant]) for quant in accuracy.QUANTITIES}
    est = estimate_of(cfg, runs, main)
    assert est["time_refined"]
    for quant in accuracy.QUANTITIES:
        assert est["quantities"][quant]["total"] == pytest.approx(true[quant], rel=1e-6), quant
    # the rounds' estimate (predict) measures the time part from the run made as a
    # companion: the same numbers; and neither it nor the estimate after it runs anything
    # that is in `runs` (the main run included)
    monkeypatch.setattr(accuracy_runs, "sample", lambda *a, **k: pytest.fail("ran a run already made"))
    for kw in ({"predict": True}, {}):
        made = accuracy_runs.Companions(MPI.COMM_SELF)
        made.runs = dict(runs)
        again = accuracy_runs.estimated(cfg, made, **kw)
        for quant in accuracy.QUANTITIES:
            assert again["quantities"][quant]["total"] == pytest.approx(true[quant], rel=1e-6), (kw, quant)
    # the steps a choice may take: 2 per interval, or a multiple of 4; the graded span long
    # enough for 8 graded steps of the coarsest time companion (2 dt at 2 per interval)
    assert [choice.divides(3600.0, h) for h in (5000.0, 1800.0, 1700.0, 900.0, 800.0)] == \
        [1800.0, 1800.0, 900.0, 900.0, 450.0]
    assert [accuracy.grading_span(h, 3600.0) for h in (1800.0, 900.0, 450.0, 150.0)] == \
        [14400.0, 14400.0, 7200.0, 3600.0]


def test_a_loose_target_starts_at_two_steps_per_interval():
    """The strip at 1e-2: the a-priori start is 16 cells at dt 1800 s (two steps per report
    interval, 26 steps where dt 900 s takes 50), met in its first round with its time part
    from (900, 1800, 3600 s); at 1e-3 the cube's dt 450 s as before."""
    cfg, _ = load_config(os.path.join(ROOT, "configs", "homogeneous.yaml"), QUIET)
    out, est, rounds = accuracy_runs.choose(cfg, MPI.COMM_SELF, 1e-2, set())
    assert [(r["cells"], r["dt"]) for r in rounds] == [(16, 1800.0)]
    assert est["time_refined"] and est["largest"] <= 0.5e-2
    assert out["time"]["grading_span"] == 14400.0 and out["solver"]["update_tolerance"] == pytest.approx(1e-6)
    first = accuracy.Choice(cfg, 1e-3, set()).cfg
    assert (first["domain"]["cells"], first["time"]["dt"]) == (40, 450.0)


def test_the_speculative_run_is_the_rounds_companion_at_two_steps(monkeypatch):
    """`cellmig run` at 1e-2 runs the first candidate (two steps per interval) before the
    choice; confirm(main=...) hands that run to the choice's round, which needs it as its
    middle companion: it is not made again, and the choice is the run made."""
    cfg, _, given = load_with_given(os.path.join(ROOT, "configs", "homogeneous.yaml"),
                                    QUIET + ["accuracy.target=1e-2"])
    first = accuracy.Choice(cfg, 1e-2, set(given)).cfg
    assert accuracy.two_steps_per_interval(first)
    main = accuracy_runs.sample(first, MPI.COMM_SELF)
    key, real = accuracy.companion_key(first), accuracy_runs.sample

    def sample(c, *a, **k):
        assert accuracy.companion_key(c) != key, "the run made was made again"
        return real(c, *a, **k)
    monkeypatch.setattr(accuracy_runs, "sample", sample)
    made = accuracy_runs.Companions(MPI.COMM_SELF)
    chosen = accuracy_runs.Speculation(cfg, first, made, given).confirm(main=main)
    assert chosen.cfg == first and chosen.rerun is None and made.runs[key] is main


def test_the_choice_refines_by_the_nominal_order_where_a_triple_is_not_asymptotic():
    """_order: the observed order of the part's worst quantity, clamped; the scheme's own
    where that quantity's triple is outside the asymptotic range (its observed order is no
    rate: soft_fast refined by order 1 to 2420 cells where 1024 met a tighter target)."""
    est = {"quantities": {"a": {"space": 3e-4, "time": 1e-5}, "b": {"space": 1e-5, "time": 9e-5}},
           "space_order": {"a": 1.0, "b": 2.6}, "time_order": {"a": 2.2, "b": 2.9},
           "part_asymptotic": {"space": {"a": True, "b": True}, "time": {"a": True, "b": True}}}
    assert choice.order_of(est, "space", 1.0, 4.0, 2.0) == 1.0           # a's, observed
    assert choice.order_of(est, "time", 0.5, 3.0, 3.0) == 2.9            # b's, observed
    est["part_asymptotic"]["space"]["a"] = False
    assert choice.order_of(est, "space", 1.0, 4.0, 2.0) == 2.0           # a's triple: nominal
    est["part_asymptotic"]["space"]["b"] = False                          # not the worst: no say
    est["part_asymptotic"]["space"]["a"] = True
    assert choice.order_of(est, "space", 1.0, 4.0, 2.0) == 1.0
    est["space_order"]["a"] = 9.0
    assert choice.order_of(est, "space", 1.0, 4.0, 2.0) == 4.0           # clamped
    est["part_asymptotic"]["space"]["a"] = False                          # one nominal order per quantity
    assert choice.order_of(est, "space", 1.0, 4.0, {"a": 1.0, "b": 2.0}) == 1.0


def test_companions_are_told_apart_by_every_discretisation_setting():
    cfg, _ = load_config(None, ["domain.cells=32", "time.dt=225 s", "time.grading=2", "time.grading_span=3600 s"])
    keys = {accuracy.companion_key(cfg)}
    for key, value in (("grading_span", 7200.0), ("order", 3), ("method", "bdf"), ("adaptive", True)):
        c = copy.deepcopy(cfg)
        c["time"][key] = value
        keys.add(accuracy.companion_key(c))
    c = copy.deepcopy(cfg)
    c.setdefault("discretisation", {})["degree"] = 3
    keys.add(accuracy.companion_key(c))
    assert len(keys) == 6


def test_the_time_order_is_one_for_all_quantities():
    """common_order: the median of the quantities' observed orders (round-off left out), so
    that one quantity whose coarse steps happen to converge fast does not get an estimate
    4× too small (soft_fast, σ_xx max at 3.25 where the others show 1.6–1.9)."""
    orders = dict(zip(accuracy.QUANTITIES, [1.9, 1.9, None, 3.25, 1.8, 1.6]))
    vf, vc = {}, {}
    for q, p in orders.items():
        f = np.full(8 if q in accuracy.SERIES else 5, 1e-3 if p else 1e-14)
        vf[q], vc[q] = f, f * (2.0 ** p if p else 3.0)
    sc = dict.fromkeys(accuracy.QUANTITIES, 1.0)
    assert accuracy.common_order(vf, vc, sc) == pytest.approx(1.9)
    E, p, _ = accuracy.extrapolated("sigma_xx_max", vf["sigma_xx_max"], vc["sigma_xx_max"], 1.0, 0.5, 3.0,
                                    order=1.9)
    assert p == pytest.approx(3.25) and E[0] == pytest.approx(-1e-3 / (2 ** 1.9 - 1))


def test_companions_coarsen_what_can_be_coarsened():
    cfg, _ = load_config(None, ["domain.cells=48", "time.dt=150 s"])
    assert companions.coarsened_space(cfg, 4)["domain"]["cells"] == 12
    assert companions.coarsened_space(cfg, 5)["domain"]["cells"] == 10       # rounded
    assert companions.coarsened_space({"domain": {"type": "interval", "cells": 6}}, 4) is None   # too few
    assert companions.coarsened_time(cfg, 2)["time"]["dt"] == 300.0
    assert companions.coarsened_space({"domain": {"type": "rectangle", "cells": [40, 1]}}, 2)["domain"]["cells"] == [20, 1]


def _within(path, base, run_sets, ref_sets, factor):
    """The estimate of the run `base + run_sets` of config `path` against the reference
    `base + ref_sets`: every quantity's within `factor` of its true error (the centroid
    of a symmetric scene, round-off on both sides, left out). Returns the estimate."""
    ref_cfg, _ = load_config(path, base + ref_sets)
    cfg, _ = load_config(path, base + run_sets)
    ref = accuracy_runs.sample(ref_cfg, MPI.COMM_SELF)
    main = accuracy_runs.sample(cfg, MPI.COMM_SELF)
    est = accuracy_runs.estimated(cfg, accuracy_runs.Companions(MPI.COMM_SELF), main=main)
    true = accuracy.difference(main, ref, accuracy.scales(ref))
    for q in accuracy.QUANTITIES:
        e = est["quantities"][q]["total"]
        if true[q] < 1e-9:
            continue
        assert true[q] / factor <= e <= factor * true[q], (q, est["quantities"][q], true[q])
    return est


def test_estimates_of_the_gradient_strip_are_within_a_factor_3_of_the_true_errors():
    """P2 BDF2 on gradient_i.yaml (4 h) against a reference 4× finer in space and 8× in time
    (its own error ≈ 1/50 of the run's): every reported quantity's estimate is within a
    factor 3 of its true error. A wrong order (e.g. the nominal 2 in time where 1.5 is
    seen) or a missing part (space or time alone) fails it."""
    est = _within(os.path.join(ROOT, "configs", "gradient_i.yaml"),
                  QUIET + ["time.end=4 h", "discretisation.degree=2", "time.method=bdf"],
                  ["domain.cells=24", "time.dt=225 s"], ["domain.cells=96", "time.dt=28.125 s"], 3)
    assert est["largest"] > 1e-5          # the run is coarse: a real error, not round-off


def test_estimates_of_a_stiff_slow_strip_at_a_loose_target_are_within_a_factor_3():
    """gradient_i with μ = 6 kPa, κ = 0.1 μm²/s (a parameter set nothing is tuned to), at
    the discretisation a 1e-3 target picks (P2, 40 cells, BDF3 graded, dt 450 s, 8 h),
    against a reference 4× finer in space and 8× in time. Its space and time errors have
    opposite signs (true edge error 3.9e-6, parts 1.4e-5 and 8.5e-6), and its first steps'
    boundary layer √(κ Δt) is finer than the mesh: with the parts' sizes added (no signs)
    the edges' estimate is 5× too large; with the space companions at 4 dt, 70×."""
    base = QUIET + ["model.material.mu=6 kPa", "model.flow_rule.kappa=0.1 um^2/s", "discretisation.degree=2",
                    "time.method=bdf", "time.order=3", "time.grading=2", "time.grading_span=7200 s"]
    est = _within(os.path.join(ROOT, "configs", "gradient_i.yaml"), base, ["domain.cells=40", "time.dt=450 s"],
                  ["domain.cells=160", "time.dt=56.25 s"], 3)
    assert est["quantities"]["disp_left"]["bound"] > 2 * est["quantities"]["disp_left"]["total"]   # they cancel


def test_the_paper_schemes_estimate_is_within_a_factor_2():
    """A discretisation the user fixed (the paper's: P1, 250 cells, backward Euler, dt 60 s,
    8 h) against P2/BDF3 on 1024 cells at dt 56.25 s: measured 1.01 for the edges, σ_xx max
    and u_x, 1.71 for the σ_xx profile (P1's stress jumps at the faces)."""
    _within(os.path.join(ROOT, "configs", "homogeneous_paper_scheme.yaml"), QUIET, [],
            ["domain.cells=1024", "discretisation.degree=2", "time.method=bdf", "time.order=3", "time.dt=56.25 s",
             "time.grading=2", "time.grading_span=3600 s"], 2)



def test_run_with_an_accuracy_meets_it_keeps_what_is_given_and_reports_the_error(tmp_path):
    d = tmp_path / "r"
    r = run_cellmig("run", "-o", str(d), "--accuracy", "3e-3", "--set", "time.end=2 h", "--set", "domain.cells=48",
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


def test_a_sweep_point_keeps_its_own_discretisation_under_a_target(tmp_path):
    """A swept discretisation key is the user's for that point: the choice keeps it."""
    d = tmp_path / "S"
    r = run_cellmig("sweep", os.path.join(ROOT, "configs", "homogeneous.yaml"), "-o", d, "--set", "time.end=2 h",
                    "--set", "accuracy.target=3e-3", *[x for s in QUIET for x in ("--set", s)],
                    "--param", "domain.cells=48")
    assert r.returncode == 0, r.stdout + r.stderr
    (point,) = [p for p in d.iterdir() if p.is_dir()]
    resolved = (point / "config.resolved.yaml").read_text()
    assert "cells: 48" in resolved and "degree: 2" in resolved     # the swept mesh kept; the degree chosen
    assert "keeping what the config gives: domain.cells" in (point / "run.log").read_text()


def test_a_fixed_discretisation_that_misses_the_target_is_a_warning(tmp_path):
    d = tmp_path / "r"
    r = run_cellmig("run", "-o", str(d), "-q", "--accuracy", "1e-5", "--set", "time.end=1 h", "--set", "domain.cells=40",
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
    par = accuracy_runs.estimated(cfg, accuracy_runs.Companions(comm))
    ser = accuracy_runs.estimated(cfg, accuracy_runs.Companions(MPI.COMM_SELF))
    for q in accuracy.QUANTITIES:
        for part in ("space", "time"):
            assert par["quantities"][q][part] == pytest.approx(ser["quantities"][q][part], rel=1e-6, abs=1e-13), (q, part)
