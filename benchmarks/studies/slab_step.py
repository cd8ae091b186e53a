"""The slab's step cost: wall time per step, Newton iterations and factorisations of the
3-step slab run, for the Newton/Jacobian policies side by side (docs/solvers.md).

    python benchmarks/studies/slab_step.py [--quick] [--cells 40,4,4] [--end "30 min"] [--repeat 2]
                                   [--variants full,reuse,...] [--out FILE]

Each case is the run a user starts, `cellmig run configs/slab_strip.yaml --set
domain.cells=[40,4,4] --set time.end="30 min"`, in its own process (fresh PETSc options), with
the variant's PETSc options on the command line; the numbers come from its run.json
(segments[-1]: wall seconds, steps, Newton iterations, PETSc's event times; solver.choice:
the Jacobians assembled and reused). Medians over `repeat` runs; the final history.csv row
of every variant is compared with the full-Newton one (the largest relative difference).
With CELLMIG_CPU_LOCK=/tmp/cellmig-cpu.lock each run holds the shared CPU lock
(benchmarks/cpu_lock.py). --quick: cells [6,2,2], 2 steps, 1 repeat (a smoke test).
Writes benchmarks/results/slab_step.json (under "quick" or "full").
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

from cpu_lock import held  # noqa: E402
from common import write_result  # noqa: E402

# name -> (PETSc options on the command line, environment, what it is)
VARIANTS = {
    "full": (["-snes_lag_jacobian", "1"], {},
             "full Newton (bt line search): a new Jacobian and factorisation every Newton iteration"),
    "tight": (["-snes_lag_jacobian", "1", "-snes_atol", "1e-12", "-snes_rtol", "1e-13", "-snes_stol", "1e-16",
               "-snes_max_it", "50"], {},
              "full Newton to 1e-12: the reference the others' Newton error is measured against"),
    "full-basic": (["-snes_lag_jacobian", "1", "-snes_linesearch_type", "basic"], {},
                   "full Newton without line search"),
    "lag2": (["-snes_lag_jacobian", "2", "-snes_lag_jacobian_persists"], {},
             "PETSc's lag (the iterative default's): a new Jacobian every 2nd Newton iteration, across steps, bt"),
    "default": ([], {}, "cellmig's default in 3D, direct: Jacobian reuse while ||F|| falls 2x an iteration, "
                       "no line search, the guess extrapolated (core/solvers.py)"),
    "default-bt": (["-snes_linesearch_type", "bt"], {}, "the default with the bt line search"),
    "default-no-extrap": (["-ts_theta_initial_guess_extrapolate", "false"], {},
                          "the default, the guess the last step's solution"),
    "default-theta0.8": ([], {"CELLMIG_REUSE_CONTRACTION": "0.8"}, "the default, reuse while ||F|| falls 1.25x"),
    "default-blas1": ([], {"OPENBLAS_NUM_THREADS": "1"}, "the default, one BLAS thread (MUMPS)"),
    "default-blas2": ([], {"OPENBLAS_NUM_THREADS": "2"}, "the default, two BLAS threads (MUMPS)"),
}


def one_run(cells, end, petsc, env_extra):
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "cellmig.cli", "run", os.path.join(ROOT, "configs", "slab_strip.yaml"),
               "-o", tmp, "--set", f"domain.cells=[{','.join(map(str, cells))}]", "--set", f"time.end={end}",
               "--set", "output.fields=false", "--set", "output.figures=false", "-q"] + list(petsc)
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        env.update(env_extra)
        with held():
            t0 = time.perf_counter()
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
            wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}\n{r.stderr[-3000:]}")
        run = json.load(open(os.path.join(tmp, "run.json")))
        with open(os.path.join(tmp, "history.csv")) as fh:
            rows = list(csv.DictReader(fh))
    seg = run["segments"][-1]
    tm = seg["timing"]
    choice = run.get("solver", {}).get("choice", {})
    reuse = choice.get("jacobian_reuse") or {}
    last = {k: float(v) for k, v in rows[-1].items() if _is_number(v)}
    return {"process_wall_s": wall, "wall_s": seg["wall_seconds"], "steps": seg["steps"],
            "per_step_s": seg["wall_seconds"] / seg["steps"], "newton": seg["newton_iterations"],
            "jacobians": reuse.get("assembled"), "reused": reuse.get("reused"),
            "assembly_s": tm["assembly_seconds"], "factorisation_s": tm["factorisation_seconds"],
            "linear_solve_s": tm["linear_solve_seconds"], "policy": reuse.get("policy"), "last": last}


def _is_number(v):
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


def _compared(column: str) -> bool:
    """The solution's values in history.csv: not the step's Newton count, not the locations
    of extremes (a tie between equal values moves them by round-off)."""
    return column not in ("step", "t", "dt", "newton_its") and not column.endswith(("_x", "_y"))


def measure(cells, end, variants, repeat, log=print):
    out = {}
    # the repeats interleaved (a b c a b c): a machine whose load drifts biases no variant
    runs_of = {name: [] for name in variants}
    for _ in range(repeat):
        for name in variants:
            petsc, env, _what = VARIANTS[name]
            runs_of[name].append(one_run(cells, end, petsc, env))
    for name in variants:
        petsc, env, what = VARIANTS[name]
        runs = runs_of[name]
        med = {k: float(np.median([r[k] for r in runs])) for k in
               ("wall_s", "per_step_s", "assembly_s", "factorisation_s", "linear_solve_s", "process_wall_s")}
        first = runs[0]
        med.update(steps=first["steps"], newton=first["newton"], jacobians=first["jacobians"],
                   reused=first["reused"], policy=first["policy"], options=" ".join(petsc), env=env, what=what,
                   repeats=[r["per_step_s"] for r in runs], last=first["last"])
        out[name] = med
        log(f"{name:8s} {med['per_step_s']:6.2f} s/step  newton {med['newton']:3d}  jacobians {med['jacobians']}  "
            f"assembly {med['assembly_s']:.2f}  factor {med['factorisation_s']:.2f}  solve {med['linear_solve_s']:.2f}"
            f"  ({', '.join(f'{x:.2f}' for x in med['repeats'])})", flush=True)
    for ref_name in ("full", "tight"):
        ref = out.get(ref_name)
        if ref is None:
            continue
        for name, med in out.items():
            diffs = {k: abs(med["last"][k] - v) / max(abs(v), 1.0) for k, v in ref["last"].items()
                     if k in med["last"] and _compared(k)}
            worst = max(diffs, key=diffs.get) if diffs else None
            med[f"max_rel_diff_vs_{ref_name}"] = diffs[worst] if worst else 0.0
            med[f"worst_column_vs_{ref_name}"] = worst
    return out


def table(res):
    lines = ["| variant | s per step | Newton its | Jacobians (factorisations) | assembly s | factorisation s | "
             "solve s | final history vs full Newton | vs Newton to 1e-12 |", "|---|---|---|---|---|---|---|---|---|"]
    for name, m in res.items():
        lines.append(f"| {name} | {m['per_step_s']:.2f} | {m['newton']} | {m['jacobians']} | {m['assembly_s']:.2f} | "
                     f"{m['factorisation_s']:.2f} | {m['linear_solve_s']:.2f} | {m.get('max_rel_diff_vs_full', 0):.1e} | "
                     f"{m.get('max_rel_diff_vs_tight', 0):.1e} |")
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--cells", default=None)
    ap.add_argument("--end", default=None)
    ap.add_argument("--repeat", type=int, default=None)
    ap.add_argument("--variants", default="full,lag2,default-bt,default-no-extrap,default")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "slab_step.json"))
    a = ap.parse_args()
    cells = tuple(int(x) for x in (a.cells or ("6,2,2" if a.quick else "40,4,4")).split(","))
    end = a.end or ("20 min" if a.quick else "30 min")
    repeat = a.repeat or (1 if a.quick else 2)
    res = measure(cells, end, a.variants.split(","), repeat)
    print(table(res))
    write_result(a.out, ({"cells": list(cells), "end": end, "repeat": repeat, "variants": res}))
