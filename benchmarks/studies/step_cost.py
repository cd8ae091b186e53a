"""Per-step cost of 1D runs in the generic assembler (issue 12): in-process ms per step.

    python benchmarks/studies/step_cost.py [--repeat 5] [--label after] [--quick]
    python benchmarks/studies/step_cost.py --profile a        # cProfile of one run, sorted by tottime
    python benchmarks/studies/step_cost.py --set solver.line_search=basic --label basic   # a variant

Two scenes, both the homogeneous strip over 8 h as `cellmig run` chooses them:
  (a) the default scene's discretisation (`cellmig run`, target 1e-3): P2, 40 cells, BDF3,
      dt 450 s, graded start over 2 h;
  (b) `cellmig run configs/homogeneous.yaml --accuracy 1e-5`: P2, 512 cells, BDF3, dt 150 s,
      graded start over 1 h.
Each is one `Simulation.run` without outputs (no run folder, no error estimate), timed in
process after a warm-up run; ms per step = wall / steps, median of `repeat` runs, one run
at a time under the CPU lock when CELLMIG_CPU_LOCK names it; the process's CPU time per step
beside it (less disturbed by the other processes of a shared machine). Also counted:
residual and Jacobian evaluations per step. The result goes under `label` ("before" / "after") in
benchmarks/results/step_cost.json (other labels kept), with the git commit measured.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from cpu_lock import held  # noqa: E402

COMMON = ["accuracy.target=null", "accuracy.estimate=false", "output.fields=false", "output.figures=false",
          "discretisation.degree=2", "time.method=bdf", "time.order=3", "time.grading=2"]
SCENES = {
    "a": (None, ["domain.cells=40", "time.dt=450 s", "time.grading_span=7200 s"]),
    "b": ("configs/homogeneous.yaml", ["domain.cells=512", "time.dt=150 s", "time.grading_span=3600 s"]),
}


EXTRA: list[str] = []     # --set overrides of the command line (e.g. solver.line_search=basic)


def make(scene: str, end: str | None = None):
    from mpi4py import MPI
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    path, sets = SCENES[scene]
    sets = COMMON + sets + ([f"time.end={end}"] if end else []) + EXTRA
    cfg, _ = load_config(os.path.join(ROOT, path) if path else None, sets)
    return Simulation(cfg, None, MPI.COMM_WORLD)


def one_run(scene: str, end: str | None = None) -> dict:
    """One run: wall seconds of Simulation.run, steps, residual/Jacobian evaluations, summary."""
    sim = make(scene, end)
    asm = sim.problem.assembler
    counts = {"residual": 0, "jacobian": 0}
    res, jac = asm.residual, asm.jacobian_values

    def counted_res(*a, **k):
        counts["residual"] += 1
        return res(*a, **k)

    def counted_jac(*a, **k):
        counts["jacobian"] += 1
        return jac(*a, **k)

    asm.residual, asm.jacobian_values = counted_res, counted_jac
    t0, c0 = time.perf_counter(), time.process_time()
    info = sim.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = sim.summary()
    n = int(sim.layout.nglobal)
    sim.destroy()
    steps = int(info["steps_taken"])
    return {"wall": wall, "cpu": cpu, "steps": steps, "unknowns": n, "newton": int(info["newton"]),
            "residuals_per_step": counts["residual"] / steps, "jacobians_per_step": counts["jacobian"] / steps,
            "x_max": float(s["x_max"]), "sigma_xx_max": float(s["sigma_xx_max"])}


def measure(scene: str, repeat: int, end: str | None = None) -> dict:
    with held():
        one_run(scene, end)                           # warm-up: imports, caches, PETSc set-up
    runs = []
    for _ in range(repeat):
        with held():
            runs.append(one_run(scene, end))
    ms = [1e3 * r["wall"] / r["steps"] for r in runs]
    cpu = [1e3 * r["cpu"] / r["steps"] for r in runs]
    out = dict(runs[0])
    out.pop("wall")
    out.pop("cpu")
    out.update(ms_per_step=float(np.median(ms)), ms_per_step_all=[round(x, 4) for x in ms],
               cpu_ms_per_step=float(np.median(cpu)), run_seconds=float(np.median([r["wall"] for r in runs])))
    return out


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def profile(scene: str, top: int) -> None:
    import cProfile
    import pstats
    one_run(scene)
    pr = cProfile.Profile()
    with held():
        pr.enable()
        r = one_run(scene)
        pr.disable()
    print(json.dumps(r))
    pstats.Stats(pr).sort_stats("tottime").print_stats(top)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--label", default="after", help="key of the results file (before / after)")
    ap.add_argument("--scenes", default="ab")
    ap.add_argument("--quick", action="store_true", help="1 h scenes, 1 repeat: the machinery only")
    ap.add_argument("--profile", choices=sorted(SCENES), help="cProfile one run of this scene instead")
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for both scenes (e.g. solver.line_search=basic)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "step_cost.json"))
    a = ap.parse_args(argv)
    EXTRA[:] = a.set
    if a.profile:
        profile(a.profile, a.top)
        return
    end = "1 h" if a.quick else None
    repeat = 1 if a.quick else a.repeat
    result = {"commit": git_commit(), "repeat": repeat, "end": end or "8 h", "sets": list(a.set)}
    for sc in a.scenes:
        result[sc] = measure(sc, repeat, end)
        r = result[sc]
        print(f"({sc}) {r['unknowns']} unknowns, {r['steps']} steps: {r['ms_per_step']:.3f} ms/step "
              f"(CPU {r['cpu_ms_per_step']:.3f}) "
              f"({r['residuals_per_step']:.2f} residuals, {r['jacobians_per_step']:.2f} Jacobians per step)",
              flush=True)
    if a.quick:
        return
    from common import write_result
    write_result(a.out, result, a.label)


if __name__ == "__main__":
    main()
