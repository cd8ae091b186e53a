"""Accuracy on request: does a run asked for an error get it, and does it say so truthfully?

For each scene (the paper's, and parameter sets no test is tuned to) and each target
1e-2 … 1e-5: `accuracy_runs.choose` picks the discretisation; the run's reported quantities
are compared with a converged reference (the chosen scheme — P2, BDF3, graded start — on
4× the finest chosen mesh at 1/4 of its smallest step). Reported per run and quantity: estimated and true error, their ratio; per
target: whether the true error met it, and the cost (the chosen run alone and with its
estimate and the rounds of the choice). Writes benchmarks/results/accuracy_on_request.json
and prints a table. `--quick`: one scene, two targets, 2 h.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from mpi4py import MPI

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from common import write_result  # noqa: E402

from cellmig import accuracy  # noqa: E402
from cellmig.app import accuracy_runs  # noqa: E402
from cellmig.config import load_config  # noqa: E402

CONFIGS = os.path.join(os.path.dirname(HERE), "configs")
QUIET = ["output.fields=false", "output.figures=false"]

SCENES = {   # name: (config, extra sets) — the last two are parameter sets no test tunes to
    "homogeneous": ("homogeneous.yaml", []),
    "gradient_i": ("gradient_i.yaml", []),
    "gradient_ii": ("gradient_ii.yaml", []),
    "stiff_slow": ("gradient_i.yaml", ["model.material.mu=6 kPa", "model.flow_rule.kappa=0.1 um^2/s"]),
    "soft_fast": ("homogeneous.yaml", ["model.material.mu=1 kPa", "model.flow_rule.kappa=1 um^2/s",
                                       "model.traction.f_ref=0.4 kPa"]),
}
FREE = ["domain.cells", "discretisation.degree", "time.dt", "time.method"]


def scene_cfg(name, extra, end):
    path, sets = SCENES[name]
    cfg, _ = load_config(os.path.join(CONFIGS, path), QUIET + sets + extra + [f"time.end={end}"])
    return cfg


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "accuracy_on_request.json"))
    ap.add_argument("--scenes", nargs="*", help=f"a subset of {', '.join(SCENES)}")
    a = ap.parse_args()
    comm = MPI.COMM_SELF
    scenes = a.scenes or (["gradient_i"] if a.quick else list(SCENES))
    targets = [1e-2, 1e-3] if a.quick else [1e-2, 1e-3, 1e-4, 1e-5]
    end = "2 h" if a.quick else "8 h"
    rows = []
    for name in scenes:
        chosen = {}
        for target in targets:
            cfg = scene_cfg(name, [], end)
            t0 = time.perf_counter()
            out, est, rounds = accuracy_runs.choose(cfg, comm, target, set())
            chosen[target] = (out, est, rounds, time.perf_counter() - t0)
        # one reference per scene, finer than every chosen run
        nmax = max(o["domain"]["cells"] for o, *_ in chosen.values())
        dtmin = min(o["time"]["dt"] for o, *_ in chosen.values())
        # the chosen scheme itself (P2, BDF3, graded start), 4× finer in space and time: a
        # uniform BDF2 reference converges like dt^1.5 (the polarisation jump at t = 0) and at
        # dt/4 of the 1e-5 choice its own error is ≈ 1e-5 (measured), as large as the target
        interval = float(cfg["time"]["end"]) / accuracy.DEFAULT_SAMPLES
        ref_cfg = scene_cfg(name, ["discretisation.degree=2", "time.method=bdf", "time.order=3", "time.grading=2",
                                   f"time.grading_span={accuracy.grading_span(dtmin / 4, interval)} s",
                                   f"domain.cells={4 * nmax}", f"time.dt={dtmin / 4} s"], end)
        ref = accuracy_runs.sample(ref_cfg, comm)
        for target, (out, est, rounds, wall) in chosen.items():
            main_run = accuracy_runs.sample(out, comm)
            true = accuracy.difference(main_run, ref, accuracy.scales(ref))
            for q in accuracy.QUANTITIES:
                e = est["quantities"][q]["total"]
                rows.append({"scene": name, "target": target, "quantity": q, "estimated": e, "true": true[q],
                             "ratio": e / true[q] if true[q] > 1e-12 else float("nan"),
                             "cells": out["domain"]["cells"], "dt": out["time"]["dt"],
                             "run_seconds": main_run["wall"], "total_seconds": wall, "rounds": len(rounds)})
    meet = [r["true"] <= r["target"] for r in rows]
    ratios = np.array([r["ratio"] for r in rows if np.isfinite(r["ratio"])])
    within3 = float(np.mean((ratios >= 1 / 3) & (ratios <= 3))) if len(ratios) else float("nan")
    summary = {"runs": len(rows), "true_error_meets_target": float(np.mean(meet)),
               "estimate_within_factor_3": within3,
               "ratio_median": float(np.median(ratios)) if len(ratios) else None,
               "ratio_min": float(ratios.min()) if len(ratios) else None,
               "ratio_max": float(ratios.max()) if len(ratios) else None}
    print(f"{'scene':12s} {'target':>7s} {'quantity':18s} {'estimated':>10s} {'true':>10s} {'ratio':>6s} "
          f"{'cells':>5s} {'dt s':>7s} {'run s':>6s} {'all s':>6s}")
    for r in rows:
        print(f"{r['scene']:12s} {r['target']:7.0e} {r['quantity']:18s} {r['estimated']:10.2e} {r['true']:10.2e} "
              f"{r['ratio']:6.2f} {r['cells']:5d} {r['dt']:7.2f} {r['run_seconds']:6.2f} {r['total_seconds']:6.2f}")
    print(json.dumps(summary, indent=1))
    write_result(a.out, {"quick": a.quick, "summary": summary, "rows": rows})


if __name__ == "__main__":
    main()
