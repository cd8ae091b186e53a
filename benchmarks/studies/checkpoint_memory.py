"""Peak memory of a rank while checkpointing and restarting, against its peak while running.

    python benchmarks/studies/checkpoint_memory.py [--cells 800 208] [--quick] [--container h5|npz|both]
    mpiexec -n 2 python benchmarks/studies/checkpoint_memory.py ...

The scene is the membrane strip (P1 u, p: 3 unknowns per vertex) on a crossed rectangle;
the default 980 × 255 cells give about 1.0e6 unknowns. Peaks are the kernel's high-water
mark of the resident set (VmHWM), reset before each phase (`/proc/self/clear_refs` = 5), so
C allocations (PETSc, MUMPS, HDF5) count and nothing is sampled:

- running: from the start of time stepping to the last step (assembly, MUMPS factors);
- checkpoint: `Simulation.checkpoint()` called after the last step, inside the run (the
  solver still alive, as with `output.checkpoint_every`);
- restart: a new process builds the scene and restores the checkpoint (`restore`).

Ratios are peak / running peak of the same rank; the target is < 1.5. Results go to
benchmarks/results/checkpoint_memory[_quick].json (one record per container and rank count).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)


def _status(key: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0      # kB → MB
    return float("nan")


def reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def peak_mb() -> float:
    return _status("VmHWM")


def _config(cells, steps):
    from cellmig.config import load_config
    nx, ny = cells
    sets = [f"domain.cells=[{nx}, {ny}]", f"domain.width={500.0 * ny / nx * 2:.6g} um", "time.dt=60 s",
            f"time.end={60 * steps} s", "output.fields=false", "output.figures=false", "output.checkpoint_every=0"]
    cfg, _ = load_config(os.path.join(ROOT, "configs", "membrane_strip.yaml"), sets)
    return cfg


def phase_run(args):
    """Run `steps` steps, then checkpoint inside the last step; per-rank peaks."""
    from mpi4py import MPI

    from cellmig.core import checkpoint_h5
    from cellmig.model.simulation import Simulation
    comm = MPI.COMM_WORLD
    if args.container == "npz":
        checkpoint_h5.available = lambda: False
    cfg = _config(args.cells, args.steps)
    t0 = time.perf_counter()
    sim = Simulation(cfg, args.dir, comm)
    setup = time.perf_counter() - t0
    rec = {"unknowns": sim.layout.nglobal, "setup_s": setup}
    can_reset = reset_peak()

    def on_step(s, step, t, dt, its):
        if step == args.steps:
            rec["running_mb"] = peak_mb()
            reset_peak()
            t1 = time.perf_counter()
            s.checkpoint()
            rec["checkpoint_s"] = time.perf_counter() - t1
            rec["checkpoint_mb"] = peak_mb()
    sim.run(on_step=on_step)
    sim.close()
    rec["reset_ok"] = can_reset
    out = comm.gather(rec, root=0)
    if comm.Get_rank() == 0:
        print(json.dumps(out))
    sim.destroy()


def phase_restore(args):
    from mpi4py import MPI

    from cellmig.core import checkpoint
    from cellmig.model.simulation import Simulation
    comm = MPI.COMM_WORLD
    cfg = _config(args.cells, args.steps)
    reset_peak()
    t0 = time.perf_counter()
    sim = Simulation(cfg, args.dir, comm)
    build_mb = peak_mb()
    reset_peak()
    t1 = time.perf_counter()
    sim.restore(checkpoint.find(os.path.join(args.dir, "checkpoints")))
    rec = {"build_mb": build_mb, "restore_mb": peak_mb(), "restore_s": time.perf_counter() - t1,
           "build_s": t1 - t0}
    out = comm.gather(rec, root=0)
    if comm.Get_rank() == 0:
        print(json.dumps(out))
    sim.close()
    sim.destroy()


def _spawn(ranks, phase, args, container, d):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = (["mpiexec", "-n", str(ranks)] if ranks > 1 else []) + [
        sys.executable, os.path.abspath(__file__), "--phase", phase, "--dir", d, "--container", container,
        "--cells", str(args.cells[0]), str(args.cells[1]), "--steps", str(args.steps)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=3600)
    if r.returncode != 0:
        raise RuntimeError(r.stdout + r.stderr)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, nargs=2, default=[980, 255])
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="a 100 × 26 membrane (≈16k unknowns), seconds")
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--container", default="both", choices=["h5", "npz", "both"])
    ap.add_argument("--phase", choices=["run", "restore"])
    ap.add_argument("--dir")
    ap.add_argument("--out")
    ap.add_argument("--append", action="store_true", help="add to the results already in --out")
    args = ap.parse_args(argv)
    if args.phase == "run":
        return phase_run(args)
    if args.phase == "restore":
        return phase_restore(args)
    import tempfile
    if args.quick:
        args.cells = [100, 26]
    containers = ["h5", "npz"] if args.container == "both" else [args.container]
    results = []
    for ranks in args.ranks:
        for c in containers:
            with tempfile.TemporaryDirectory() as d:
                run = _spawn(ranks, "run", args, c, d)
                rest = _spawn(ranks, "restore", args, c, d)
            rows = []
            for r, (a, b) in enumerate(zip(run, rest)):
                rows.append({"rank": r, **a, **b, "checkpoint_ratio": a["checkpoint_mb"] / a["running_mb"],
                             "restore_ratio": b["restore_mb"] / a["running_mb"]})
            rec = {"container": c, "ranks": ranks, "unknowns": run[0]["unknowns"], "per_rank": rows,
                   "max_checkpoint_ratio": max(x["checkpoint_ratio"] for x in rows),
                   "max_restore_ratio": max(x["restore_ratio"] for x in rows)}
            results.append(rec)
            print(f"{c:4s} {ranks} rank(s) {rec['unknowns']} unknowns: " + "; ".join(
                f"rank {x['rank']}: running {x['running_mb']:.0f} MB, checkpoint {x['checkpoint_mb']:.0f} MB "
                f"({x['checkpoint_ratio']:.2f}x, {x['checkpoint_s']:.2f} s), restore {x['restore_mb']:.0f} MB "
                f"({x['restore_ratio']:.2f}x, {x['restore_s']:.2f} s)" for x in rows), flush=True)
    out = args.out or os.path.join(HERE, "results", "checkpoint_memory" + ("_quick" if args.quick else "") + ".json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    if args.append and os.path.exists(out):
        old = json.load(open(out))["results"]
        keep = {(r["container"], r["ranks"]) for r in results}
        results = [r for r in old if (r["container"], r["ranks"]) not in keep] + results
    sys.path.insert(0, HERE)
    from common import write_result
    write_result(out, {"cells": args.cells, "steps": args.steps, "results": results})
    return results


if __name__ == "__main__":
    main()
