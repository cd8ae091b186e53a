"""Cost against size: wall time per step, linear-solve time per Newton step, Krylov iterations
per Newton step and peak memory against unknowns, for the membrane and the slab, direct
(MUMPS) against iterative (core/solvers.py), on 1 and 2 ranks.

    python benchmarks/scaling.py [--quick] [--scenes membrane,slab] [--solvers direct,iterative] [--lock] [--out DIR]
    python benchmarks/scaling.py --rows ROWS.jsonl           (summary and chart of rows measured before)
    python benchmarks/scaling.py --worker SCENE CELLS STEPS DT SOLVER   (one JSON line; run
        under mpiexec for 2 ranks; SOLVER = default | direct | iterative)

Writes DIR/scaling.json (rows + summary: log–log slopes, iterations N → 16 N, memory per
unknown, 2-rank speed-up) and DIR/scaling_solvers.png (benchmarks/run.py, which calls
measure(mode) for the default solver, draws scaling.png). The membrane's cells keep the strip's 500 × 20 µm
and grow in both directions (aspect ~1); the slab's grow in x, y, z (to 5.3e5 unknowns at
[160, 8, 8], run iteratively only). Each case's run is timed by the suite's rule (common.timed:
under the machine's CPU lock when CELLMIG_CPU_LOCK names it, held by rank 0); --lock names
/tmp/cellmig-cpu.lock for the workers when CELLMIG_CPU_LOCK does not.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from cpu_lock import release  # noqa: E402

LOCK = "/tmp/cellmig-cpu.lock"
# (scene, cells, steps, dt [s]) per mode
SIZES = {
    "full": {"homogeneous.yaml": (["250", "1000", "4000", "16000"], 5, 60),
             "membrane_strip.yaml": (["[250, 10]", "[500, 20]", "[1000, 40]", "[2000, 80]", "[2500, 100]"], 2, 60),
             "slab_strip.yaml": (["[20, 2, 2]", "[40, 4, 4]", "[80, 6, 6]", "[160, 8, 8]"], 1, 600)},
    "quick": {"homogeneous.yaml": (["250", "2000"], 5, 60),
              "membrane_strip.yaml": (["[50, 2]", "[100, 4]", "[200, 8]"], 2, 60),
              "slab_strip.yaml": (["[10, 1, 1]", "[20, 2, 2]"], 1, 600)},
}
SOLVER_ENV = {"default": None, "direct": "1e12", "iterative": "0"}
# cases not run direct: MUMPS's factorisation grows like N² (19 s at [80, 6, 6], 5.0 GB peak
# there), and its memory at 5.3e5 on this 24 GB machine is not known
TOO_BIG_FOR_DIRECT = {("slab_strip.yaml", "[160, 8, 8]")}
EVENTS = ("KSPSolve", "PCSetUp", "PCSetUpOnBlocks", "SNESFunctionEval", "SNESJacobianEval")


def worker(scene, cells, steps, dt, solver):
    import resource

    from mpi4py import MPI
    from petsc4py import PETSc
    PETSc.Log.begin()
    if SOLVER_ENV[solver] is not None:
        os.environ["CELLMIG_DIRECT_MAX_DOFS"] = SOLVER_ENV[solver]
    from common import CONFIGS, timed
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    comm = MPI.COMM_WORLD
    cfg, _ = load_config(os.path.join(CONFIGS, scene), [f"domain.cells={cells}", f"time.dt={dt} s",
                                                         f"time.end={dt * steps} s", "output.fields=false",
                                                         "output.figures=false"])
    sim = Simulation(cfg, None, comm)
    comm.Barrier()
    # the suite's rule (common.timed): one run (a scene run, cold on purpose: warmup 0; run
    # again it would go on from its end time), the CPU lock held by rank 0 alone (every rank
    # queueing for the one lock would deadlock at the barriers)
    wall, _, (_, info, _) = timed(lambda: (comm.Barrier(), sim.run(), comm.Barrier()), runs=1,
                                  lock=comm.rank == 0)
    ev = {e: comm.allreduce(PETSc.Log.Event(e).getPerfInfo()["time"], op=MPI.MAX) for e in EVENTS}
    mem = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, op=MPI.SUM)
    s = sim.summary()
    if comm.rank == 0:
        newton = max(info["newton"], 1)
        linear = ev["KSPSolve"] + ev["PCSetUp"] + ev["PCSetUpOnBlocks"]
        print(json.dumps({"scene": scene, "cells": cells, "dofs": int(sim.layout.nglobal), "ranks": comm.size,
                          "solver": solver, "chosen": sim.solver_info.get("choice", {}).get("default"),
                          "pc_type": sim.solver_info["pc_type"], "steps": info["steps"],
                          "per_step": wall / info["steps"], "newton": info["newton"],
                          "krylov_per_newton": sim.krylov_iterations / newton,
                          "linear_per_newton": linear / newton,
                          "jacobian_per_newton": ev["SNESJacobianEval"] / newton,
                          "residual_seconds": ev["SNESFunctionEval"], "peak_MB_total": mem,
                          "disp_right": float(s.get("disp_right", np.nan))}))


def _one(scene, cells, steps, dt, ranks, solver, timeout=1800, lock=False):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1",
               PYTHONPATH=os.path.dirname(HERE) + os.pathsep + HERE)
    cmd = ([] if ranks == 1 else ["mpiexec", "-n", str(ranks)]) + [
        sys.executable, os.path.join(HERE, "scaling.py"), "--worker", scene, cells, str(steps), str(dt), solver]
    if lock:                               # --lock: the workers' timed run under LOCK (cpu_lock.held)
        env.setdefault("CELLMIG_CPU_LOCK", LOCK)
    release()                              # this process's hold (an earlier timed run's), for the worker to take
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    if r.returncode != 0:
        return {"scene": scene, "cells": cells, "ranks": ranks, "solver": solver, "error": r.stderr[-800:]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def measure(mode: str, scenes=None, solvers=("default",), ranks=(1, 2), log=None, lock=False):
    """Rows of one JSON each. benchmarks/run.py calls measure(mode): every scene, the default
    solver, 1 and 2 ranks."""
    rows = []
    for scene, (sizes, steps, dt) in SIZES[mode].items():
        if scenes and not any(s in scene for s in scenes):
            continue
        for cells in sizes:
            for solver in solvers:
                if solver == "direct" and (scene, cells) in TOO_BIG_FOR_DIRECT:
                    continue
                for n in ranks:
                    row = _one(scene, cells, steps, dt, n, solver, lock=lock)
                    if log:
                        log(json.dumps(row)[:300])
                    rows.append(row)
    return rows


def _fit(rows, key):
    rr = sorted([r for r in rows if key in r and r[key] > 0], key=lambda r: r["dofs"])
    if len(rr) < 2:
        return None
    return float(np.polyfit(np.log([r["dofs"] for r in rr]), np.log([r[key] for r in rr]), 1)[0])


def summarise(rows):
    ok = [r for r in rows if "per_step" in r]
    out = {}
    for scene in sorted({r["scene"] for r in ok}):
        for solver in sorted({r["solver"] for r in ok}):
            for n in sorted({r["ranks"] for r in ok}):
                rr = [r for r in ok if r["scene"] == scene and r["solver"] == solver and r["ranks"] == n]
                if len(rr) < 2:      # a slope needs two sizes (the rows keep the single ones)
                    continue
                key = f"{scene} {solver} {n} rank"
                big = max(rr, key=lambda r: r["dofs"])
                small = min(rr, key=lambda r: r["dofs"])
                out[key] = {"slope": _fit(rr, "per_step"), "slope_linear": _fit(rr, "linear_per_newton"),
                            "largest_dofs": big["dofs"], "peak_MB_largest": big["peak_MB_total"],
                            "bytes_per_unknown_largest": big["peak_MB_total"] * 2**20 / big["dofs"],
                            "krylov_per_newton": {str(r["dofs"]): round(r["krylov_per_newton"], 2) for r in rr},
                            "krylov_growth_smallest_to_largest": (big["krylov_per_newton"] / small["krylov_per_newton"]
                                                                  if small["krylov_per_newton"] else None),
                            "dofs_ratio": big["dofs"] / small["dofs"]}
            ser = {r["cells"]: r for r in ok if r["scene"] == scene and r["solver"] == solver and r["ranks"] == 1}
            par = {r["cells"]: r for r in ok if r["scene"] == scene and r["solver"] == solver and r["ranks"] == 2}
            sp = {f"{ser[c]['dofs']}": ser[c]["per_step"] / par[c]["per_step"] for c in ser if c in par}
            if sp:
                out[f"{scene} {solver} speed-up 2 ranks vs 1"] = sp
    return out


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = [r for r in rows if "per_step" in r]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    styles = {"direct": "-", "iterative": "--", "default": ":"}
    for scene, mk in zip(sorted({r["scene"] for r in ok}), "osd^"):
        for solver in sorted({r["solver"] for r in ok}):
            for n in sorted({r["ranks"] for r in ok}):
                rr = sorted([r for r in ok if r["scene"] == scene and r["solver"] == solver and r["ranks"] == n],
                            key=lambda r: r["dofs"])
                if not rr:
                    continue
                lab = f"{scene.replace('.yaml', '')} {solver} {n}r"
                d = [r["dofs"] for r in rr]
                axes[0].loglog(d, [r["per_step"] for r in rr], mk + styles[solver], label=lab)
                axes[1].loglog(d, [r["linear_per_newton"] for r in rr], mk + styles[solver], label=lab)
                if solver != "direct":
                    axes[2].semilogx(d, [r["krylov_per_newton"] for r in rr], mk + styles[solver], label=lab)
    for ax, yl in zip(axes, ("wall time per step [s]", "linear solve per Newton step [s]", "Krylov its per Newton step")):
        ax.set_xlabel("unknowns")
        ax.set_ylabel(yl)
    axes[0].legend(fontsize=6)
    axes[2].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        sys.path.insert(0, HERE)
        a = sys.argv[2:]
        worker(a[0], a[1], int(a[2]), float(a[3]), a[4])
        sys.exit(0)
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scenes", default="membrane,slab")
    ap.add_argument("--solvers", default="direct,iterative")
    ap.add_argument("--ranks", default="1,2")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--lock", action="store_true", help=f"time each case under the CPU lock {LOCK} (CELLMIG_CPU_LOCK's default)")
    ap.add_argument("--rows", help="summarise these rows (JSON lines of --worker output) instead of measuring")
    a = ap.parse_args()
    if a.rows:
        rows = [json.loads(line) for line in open(a.rows) if line.strip()]
    else:
        rows = measure("quick" if a.quick else "full", a.scenes.split(","), a.solvers.split(","),
                       tuple(int(x) for x in a.ranks.split(",")), log=print, lock=a.lock)
    os.makedirs(a.out, exist_ok=True)
    res = {"mode": "quick" if a.quick else "full", "rows": rows, "summary": summarise(rows)}
    with open(os.path.join(a.out, "scaling.json"), "w") as f:
        json.dump(res, f, indent=1)
    plot(rows, os.path.join(a.out, "scaling_solvers.png"))   # scaling.png is run.py's (default solver)
    print(json.dumps(res["summary"], indent=1))
