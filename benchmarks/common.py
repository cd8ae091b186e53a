"""Shared helpers of the benchmarks: timed runs of a scene, edge trajectories, errors."""
from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from cellmig.config import load_config  # noqa: E402
from cellmig.model.simulation import Simulation  # noqa: E402

CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")
HOUR = 3600.0


def run_scene(config: str, sets: list[str], comm=None, sample_every: float = HOUR):
    """Run a scene; returns dict(wall, steps, newton, dofs, times, disp_left, disp_right, profile)."""
    from mpi4py import MPI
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
