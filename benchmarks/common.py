"""What every benchmark shares: writing a result file, timing a run, and running a scene.

- `write_result(path, result, key=None)`: the one writer of benchmarks/results/*.json. Every
  file carries `stamp()`: the git revision of the code measured, the machine (hostname, CPU
  model, cores) and the date.
- `timed(fn, runs)`: the one timing rule (below, `TIMING_RULE`).
- `run_scene`, `edge_error`, `profile_error`: a scene run in process and its errors.
- `membrane_assembly`: our membrane residual and Jacobian assembly, timed (the suite's
  scikit-fem comparison, run.py, and benchmarks/studies/assembly.py).

cellmig is imported inside the functions that need it (a scene run, a stamp), so that a
script may import this module before it sets up its own environment.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

from cpu_lock import held

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

CONFIGS = os.path.join(ROOT, "configs")
HOUR = 3600.0

TIMING_RULE = (
    "A time is the median of N whole runs (N = `runs`; a benchmark says its N), each run under the "
    "machine's CPU lock when CELLMIG_CPU_LOCK is set. A run's time is what fn measures itself when it "
    "returns a dict with a \"wall\" (a scene run's time integration alone, `run_scene`), else the "
    "whole call. Warm-up: `warmup` uncounted calls first (default 0: a whole process, or a scene run "
    "that builds its own objects, starts cold on purpose; 1 where a kept object is called again, such "
    "as an assembly, whose first call fills caches). A run longer than LONG_RUN seconds is not "
    "repeated: its spread is small against its length and repeating it costs minutes.")
LONG_RUN = 2.0


def once(fn, lock: bool = True):
    """(seconds, fn()) of one run of fn under the CPU lock (lock=False: a run on several MPI
    ranks, which must not queue for the one lock each), by TIMING_RULE's measure."""
    with (held() if lock else contextlib.nullcontext()):
        t0 = time.perf_counter()
        r = fn()
        wall = time.perf_counter() - t0
    if isinstance(r, dict) and "wall" in r:
        wall = r["wall"]
    return wall, r


def timed(fn, runs: int = 3, warmup: int = 0, lock: bool = True):
    """fn timed by TIMING_RULE: (median seconds, every run's seconds, the last result)."""
    for _ in range(warmup):
        fn()
    walls, r = [], None
    for _ in range(runs):
        w, r = once(fn, lock)
        walls.append(w)
        if w > LONG_RUN:
            break
    return statistics.median(walls), walls, r


def timed_run(fn, runs: int = 3, warmup: int = 0) -> dict:
    """timed() of a run returning a dict: that dict with "wall" the median and "walls" the runs."""
    med, walls, r = timed(fn, runs, warmup)
    r["wall"], r["walls"] = med, walls
    return r


def plain(o, drop_private: bool = False):
    """o with numpy arrays and scalars as lists and floats, dict keys as strings (and, with
    drop_private, the keys starting with "_" left out: a study's working data)."""
    if isinstance(o, dict):
        return {str(k): plain(v, drop_private) for k, v in o.items() if not (drop_private and str(k).startswith("_"))}
    if isinstance(o, (list, tuple)):
        return [plain(v, drop_private) for v in o]
    if isinstance(o, np.ndarray):
        return plain(o.tolist(), drop_private)
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return o


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def stamp() -> dict:
    """Where and when a result was measured: the code's git revision (cellmig's own
    provenance.git_revision, "-dirty" when the tree has changes), the machine and the date."""
    from cellmig.post.provenance import git_revision
    return {"revision": git_revision(), "date": time.strftime("%Y-%m-%d %H:%M"),
            "machine": {"hostname": platform.node(), "cpu": cpu_model(), "cores": os.cpu_count()}}


def write_result(path: str, result: dict, key: str | None = None) -> dict:
    """result, made JSON-ready and stamped, into `path`: the whole file, or (with `key`, such as
    "quick" or "full") that key of it with its other keys kept. Returns what was written."""
    result = dict(plain(result, drop_private=True), **stamp())
    store = result
    if key is not None:
        store = {}
        if os.path.exists(path):
            try:
                with open(path) as fh:
                    store = json.load(fh)
            except ValueError:
                store = {}
        store[key] = result
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(store, fh, indent=1, default=float)
    return result


def machine_line(res: dict) -> str:
    """"hostname (CPU, n cores), date, revision R" of a stamped result, for a report."""
    m = res.get("machine")
    if isinstance(m, dict):
        m = f"{m['hostname']} ({m['cpu']}, {m['cores']} cores)"
    return f"{m or 'an unrecorded machine'}, {res.get('date', 'an unrecorded date')}, revision {res.get('revision') or 'unrecorded'}"


def run_scene(config: str, sets: list[str], comm=None, sample_every: float = HOUR):
    """Run a scene; returns dict(wall, steps, newton, dofs, times, disp_left, disp_right, profile)."""
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(os.path.join(CONFIGS, config), sets + ["output.fields=false", "output.figures=false"])
    sim = Simulation(cfg, None, comm or MPI.COMM_WORLD)
    times, left, right = [0.0], [0.0], [0.0]
    lo, hi = sim.mesh.bounding_box()

    def on_step(s, step, t, dt, its):
        # sample at the hour marks (every scheme lands on them: dt divides an hour or is adaptive)
        if abs(t / sample_every - round(t / sample_every)) < 1e-6 and t > times[-1] + 1:
            x_min, x_max = node_extent(s)
            times.append(t)
            left.append(x_min - lo[0])
            right.append(x_max - hi[0])

    t0 = time.perf_counter()
    t_end = float(cfg["time"]["end"])
    info = sim.run(on_step=on_step, stops=np.arange(sample_every, t_end, sample_every))
    wall = time.perf_counter() - t0
    prof = sim.write_profile() if sim.mechanics else None
    out = {"wall": wall, "steps": info["steps"], "newton": info["newton"], "dofs": sim.layout.nglobal,
           "times": np.array(times), "disp_left": np.array(left), "disp_right": np.array(right), "profile": prof,
           "rejected": info.get("rejected", 0)}
    sim.destroy()
    return out


def membrane_assembly(n, repeat, comm=None, length=1.0, lock=None):
    """Median residual and Jacobian times of the neo-Hookean membrane momentum + friction on an
    n×n mesh of side `length`, on `comm` (default COMM_WORLD), by TIMING_RULE: a kept problem
    assembled again, so warmup=1; the CPU lock held by rank 0 alone (lock=None; every rank
    queueing for the one lock would deadlock at the barriers)."""
    from mpi4py import MPI

    from cellmig.core import mesh as meshes
    from cellmig.core.fields import Field, FieldLayout
    from cellmig.core.problem import Problem
    from cellmig.materials.neohookean import NeoHookean
    from cellmig.physics.reductions import Membrane
    from cellmig.physics.terms import Friction, Momentum
    comm = comm or MPI.COMM_WORLD
    lock = comm.rank == 0 if lock is None else lock
    t0 = time.perf_counter()
    mesh = meshes.rectangle(comm, n, n, (0, 0), (length, length), diagonal="right")
    lay = FieldLayout(mesh, [Field("u", 2, 1)])
    red = Membrane()
    prob = Problem(lay, [Momentum(red, NeoHookean(2.5), 6.0), Friction(red, 1.0)], quadrature_degree=2)
    setup = time.perf_counter() - t0
    X = prob.create_global()
    rng = np.random.default_rng(comm.rank)
    X.setArray(0.01 * rng.standard_normal(X.getLocalSize()))
    Xd = X.duplicate()
    Xd.setArray(0.01 * rng.standard_normal(X.getLocalSize()))
    F = X.duplicate()

    def together(fn):                # every rank starts and ends a run at once
        return lambda: (comm.Barrier(), fn(), comm.Barrier())

    res_s = timed(together(lambda: prob.assemble_residual(0.0, X, Xd, F)), repeat, warmup=1, lock=lock)[0]
    jac_s = timed(together(lambda: prob.assemble_jacobian(0.0, X, Xd, 10.0, prob.J)), repeat, warmup=1,
                  lock=lock)[0]
    return {"dofs": int(lay.nglobal), "cells": int(mesh.global_num_cells()), "setup_s": setup,
            "residual_s": res_s, "jacobian_s": jac_s}


def node_extent(sim):
    """The least and largest current x of the nodes: the summary's x_min and x_max (the same
    numbers), without the rest of a summary row (σ, centroids, tractions: 0.33 ms of a 1D
    strip's, 2.6 ms of 8 hourly samples). The timed runs sample only the edges, and the
    peers' sampled edges cost them nothing either (solve_ivp's t_eval)."""
    from mpi4py import MPI
    idx, X, _ = sim.layout.field_slices_of_local("u")
    U = sim.local_solution()
    x = sim.parts.reduction.positions(X, U[idx])[:, 0]
    ext = np.array([-float(x.min()) if len(x) else -np.inf, float(x.max()) if len(x) else -np.inf])
    if sim.comm.Get_size() > 1:
        sim.comm.Allreduce(MPI.IN_PLACE, ext, op=MPI.MAX)
    return -float(ext[0]), float(ext[1])


def edge_error(run, ref):
    """max over the sampled times of |d − d_ref| / |d_ref| for both edges (relative to the displacement)."""
    n = min(len(run["times"]), len(ref["times"]))
    assert np.allclose(run["times"][:n], ref["times"][:n])
    errs = []
    for k in ("disp_left", "disp_right"):
        d, r = run[k][1:n], ref[k][1:n]
        errs.append(np.max(np.abs(d - r) / np.abs(r)))
    return float(max(errs))


def profile_error(run, ref):
    """max |σ_xx − σ_ref| / max σ_ref of the final profile, the reference interpolated at x."""
    a, r = run["profile"], ref["profile"]
    if a is None or r is None:
        return float("nan")
    s = np.interp(a[:, 0], r[:, 0], r[:, 2])
    return float(np.max(np.abs(a[:, 2] - s)) / np.max(np.abs(r[:, 2])))
