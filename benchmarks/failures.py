"""Where methods fail: each case measured, as numbers the doc explains."""
from __future__ import annotations

import os
import sys

import numpy as np
from mpi4py import MPI

from common import CONFIGS, edge_error, run_scene

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))


def _tv_excess(p):
    """Total variation beyond a monotone profile from p[0] to p[-1]: 0 without oscillations."""
    return float(np.abs(np.diff(p)).sum() - abs(p[-1] - p[0]))


def crank_nicolson(quick):
    """θ = ½ with the jump of p at the edges: oscillations that backward Euler damps."""
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    out = {}
    for method in ("cn", "beuler"):
        cfg, _ = load_config(os.path.join(CONFIGS, "homogeneous.yaml"),
                             [f"time.method={method}", "time.dt=300 s", "time.end=30 min", "output.fields=false"])
        sim = Simulation(cfg, None, MPI.COMM_SELF)
        tv = []

        def on_step(s, step, t, dt, its):
            x, p = s.layout.owned_node_values("p", s.local_solution())
            order = np.argsort(x[:, 0])
            tv.append(_tv_excess(p[order, 0]))
        sim.run(on_step=on_step)
        out[method] = {"tv_excess_per_step": tv, "warnings": sim.warnings}
    return out


def explicit_diffusion(quick):
    """Forward Euler on the p-equation (lumped P1 mass): stable only for Δt ≤ h²/(2κ)."""
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(None, ["model.mechanics=false", "domain.cells=100", "output.fields=false"])
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    prob = sim.problem
    h, kappa = 500.0 / 100, 0.3
    limit = h * h / (2 * kappa)
    X0 = prob.create_global()
    one = X0.duplicate()
    one.set(1.0)
    R0, R1 = X0.duplicate(), X0.duplicate()
    prob.assemble_residual(0.0, X0, X0, R0)
    prob.assemble_residual(0.0, X0, one, R1)
    ML = R1.getArray() - R0.getArray()                       # row sums of the mass matrix
    res = {"limit_dt": limit}
    for factor in (0.9, 1.1):
        dt = factor * limit
        X = X0.copy()
        F = X.duplicate()
        zero = X.duplicate()
        zero.set(0.0)
        nsteps = int(round(3600.0 / dt))
        growth = []
        for n in range(nsteps):
            prob.assemble_residual(0.0, X, zero, F)
            X.setArray(X.getArray() - dt * F.getArray() / ML)
            if n % max(1, nsteps // 20) == 0:
                growth.append(float(np.abs(X.getArray()).max()))
        res[f"dt={factor}x"] = {"dt": dt, "steps": nsteps, "max_abs_p": float(np.abs(X.getArray()).max()),
                                "history": growth}
    return res


def newton_line_search(quick):
    rows = []
    cases = [("2.5 kPa", "2 h"), ("2.5 kPa", "8 h"), ("0.05 kPa", "8 h")] if not quick else [("2.5 kPa", "8 h")]
    for mu, dt in cases:
        for ls in ("basic", "bt"):
            try:
                r = run_scene("gradient_ii.yaml", [f"solver.line_search={ls}", f"time.dt={dt}", "time.dt_min=1 s",
                                                   "solver.snes_max_it=50", f"model.material.mu={mu}"],
                              sample_every=8 * 3600.0)
                rows.append({"mu": mu, "dt": dt, "line_search": ls, "ok": True, "wall": r["wall"], "steps": r["steps"],
                             "newton": r["newton"], "rejected": r["rejected"], "disp_right": float(r["disp_right"][-1])})
            except Exception as exc:
                rows.append({"mu": mu, "dt": dt, "line_search": ls, "ok": False, "reason": str(exc)[:200]})
    return rows


def mixed_pairs(quick):
    """Inf–sup constants of P2–P1 and P1–P1 on three meshes, and the pressure's node-to-node
    oscillation in the slab scene."""
    import test_reductions as tr
    out = {"inf_sup": {"P2-P1": [tr.inf_sup(n, 2) for n in (2, 3, 4)], "P1-P1": [tr.inf_sup(n, 1) for n in (2, 3, 4)]}}
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    for name, deg in (("P2-P1", 2), ("P1-P1", 1)):
        cfg, _ = load_config(os.path.join(CONFIGS, "slab_strip.yaml"),
                             [f"discretisation.degree={deg}", "domain.cells=[40, 2, 2]", "time.end=1 h",
                              "output.fields=false"])
        sim = Simulation(cfg, None, MPI.COMM_SELF)
        sim.run()
        x, pi = sim.layout.owned_node_values("Pi", sim.local_solution())
        # bottom-front row of pressure nodes along x: neighbour-to-neighbour second differences
        row = (np.abs(x[:, 1] - x[:, 1].min()) < 1e-9) & (np.abs(x[:, 2]) < 1e-9)
        order = np.argsort(x[row, 0])
        prow = pi[row, 0][order]
        out[name] = {"warnings": sim.warnings,
                     "pressure_second_difference_max": float(np.abs(np.diff(prow, 2)).max()),
                     "pressure_range": float(prow.max() - prow.min())}
    return out


def runaway(quick):
    """Hypothesis (ii) on the unbounded linear gradient against a gel with plateaus."""
    T = "24 h" if quick else "48 h"
    lin = run_scene("gradient_ii.yaml", [f"time.end={T}", "time.dt=5 min"])
    clip = run_scene("gradient_ii.yaml", [f"time.end={T}", "time.dt=5 min", "model.substrate.type=clipped_linear",
                                          "model.substrate.E_min=2 kPa", "model.substrate.E_max=40 kPa"])
    def speeds(r):
        c = 0.5 * (r["disp_left"] + r["disp_right"])
        return list(np.diff(c) / 1.0)          # μm per hour of the centre of the extent
    return {"linear": {"centre_speed_um_per_h": speeds(lin), "final_right": float(lin["disp_right"][-1])},
            "clipped": {"centre_speed_um_per_h": speeds(clip), "final_right": float(clip["disp_right"][-1])}}


def coarse_boundary_layer(quick):
    """A mesh coarser than √(κ t) early in the run: the edge positions at 1 h, and the warning."""
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    # quick (the test suite's): a coarser reference and two meshes, the same table
    dt = "10 s" if quick else "5 s"
    ref = run_scene("homogeneous.yaml", [f"domain.cells={400 if quick else 1000}", f"time.dt={dt}", "time.end=1 h"],
                    sample_every=600.0)
    out = []
    for n in ((25, 100) if quick else (25, 50, 100, 250)):
        r = run_scene("homogeneous.yaml", [f"domain.cells={n}", f"time.dt={dt}", "time.end=1 h"], sample_every=600.0)
        cfg, _ = load_config(os.path.join(CONFIGS, "homogeneous.yaml"), [f"domain.cells={n}", f"time.dt={dt}"])
        w = Simulation(cfg, None, MPI.COMM_SELF).warnings
        out.append({"cells": n, "h_um": 500.0 / n, "layer_10min_um": float(np.sqrt(0.3 * 600)),
                    "edge_error": edge_error(r, ref), "warned": bool(w)})
    return out
