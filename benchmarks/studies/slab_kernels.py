"""3D slab assembly kernels: residual and Jacobian of cellmig against FElupe, side by side.

    python benchmarks/studies/slab_kernels.py [--cells 40,4,4 80,6,6] [--repeat 3] [--run] [--quick]
                                      [--no-felupe] [--no-install] [--out ...] [--png ...]

Ours: configs/slab_strip.yaml (solid, u P2 – Π P1 Taylor–Hood, polarisation p P2, the
14-point degree-5 tetrahedron rule) at a perturbed state (random displacement and rates,
a step of 10 min); residual = gather + terms + scatter + localToGlobal, Jacobian = terms +
element matrices + setValuesCOO + assemble (Problem.assemble_residual / assemble_jacobian).

Theirs: FElupe's `SolidBodyNearlyIncompressible` (u–p–J, p and J̄ cell-wise and condensed)
with its hand-written NeoHooke (μ = 2.5 kPa, bulk 5000 kPa) on the same box (500 × 10 × 6
µm, the same cells split into 6 tetrahedra each, P2 `RegionQuadraticTetra`) with
`TetrahedronQuadrature(order=5)`: 14 points, the exactness of ours; `assemble.vector()`
and `assemble.matrix()` (scipy sparse) at a perturbed displacement. FElupe is optional: if
it is not importable, the script makes its own venv under
~/.cache/cellmig/peer-venvs/felupe (pip from PyPI) unless --no-install, and runs it there
in a subprocess (same numpy version as ours where possible).

Reported: medians of `repeat` timings, unknowns, unknowns per second of residual +
Jacobian (FElupe: of vector + matrix) and their ratios; with --run also the 3-step slab run
at [40, 4, 4] (`cellmig run configs/slab_strip.yaml --set time.end="30 min"`), seconds per
step with its split (assembly, factorisation, solve). The baseline (the numbers measured
before the fast kernels, at the commit named in BASELINE) is kept in the JSON beside them.
Writes benchmarks/results/slab_kernels.json and slab_kernels.png.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

from common import timed, write_result  # noqa: E402

FELUPE = "felupe==11.3.0"
PEER_VENV = os.path.expanduser("~/.cache/cellmig/peer-venvs/felupe")
BOX = (500.0, 10.0, 6.0)          # µm: configs/slab_strip.yaml's box

# Measured at the start of the work on the fast kernels (same machine, same script
# method: medians of 3 at the perturbed state below), at commit d38c4b3 — which already
# had the 14-point rule and the closed-form det/inverse (commit 6942ab2). "issue" are the
# numbers of issue 11, measured before 6942ab2 (27-point collapsed rule).
BASELINE = {
    "commit": "d38c4b3",
    "40,4,4": {"dofs": 34874, "residual_s": 0.161, "jacobian_s": 1.263},
    "80,6,6": {"dofs": 151662, "residual_s": 0.812, "jacobian_s": 6.714},
    "run_40,4,4": {"steps": 3, "newton": 14, "wall_s": 61.94, "per_step_s": 20.65, "assembly_s": 26.14,
                   "factorisation_s": 33.77, "linear_solve_s": 0.80},
    "issue": {"40,4,4": {"residual_s": 0.75, "jacobian_s": 3.2, "per_step_s": 27.6},
              "80,6,6": {"residual_s": 3.6, "jacobian_s": 14.1}},
}


def ours(cells, repeat, seed=0):
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    t0 = time.perf_counter()
    cfg, _ = load_config(os.path.join(ROOT, "configs", "slab_strip.yaml"),
                         [f"domain.cells=[{','.join(map(str, cells))}]", "output.fields=false", "output.figures=false"])
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    setup = time.perf_counter() - t0
    prob, a = sim.problem, sim.problem.assembler
    rng = np.random.default_rng(seed)
    X = prob.create_global()
    X.setArray(0.05 * rng.standard_normal(X.getLocalSize()))      # |∇u| ~ 0.1 on the cells
    Xd = X.duplicate()
    Xd.setArray(0.01 * rng.standard_normal(X.getLocalSize()))
    R = X.duplicate()
    a.dt = 600.0
    out = {"cells": list(cells), "tets": int(a.nc), "dofs": int(sim.layout.nglobal), "setup_s": setup,
           "points": int(len(a.main.quad.weights)),
           "residual_s": timed(lambda: prob.assemble_residual(0.0, X, Xd, R), repeat, warmup=1)[0],
           "jacobian_s": timed(lambda: prob.assemble_jacobian(0.0, X, Xd, 10.0, prob.J), repeat, warmup=1)[0]}
    sim.destroy()
    return out


_FELUPE_WORKER = r'''
import json, sys, time
import numpy as np
import felupe as fem
cells, repeat, box = json.loads(sys.argv[1])
nx, ny, nz = cells
t0 = time.perf_counter()
hexa = fem.Cube(a=(0, 0, 0), b=tuple(box), n=(nx + 1, ny + 1, nz + 1))
tet = fem.mesh.add_midpoints_edges(fem.mesh.triangulate(hexa, mode=3))      # 6 P2 tets a hexahedron
q = fem.TetrahedronQuadrature(order=5)
region = fem.RegionQuadraticTetra(tet, quadrature=q)
field = fem.FieldContainer([fem.Field(region, dim=3)])
solid = fem.SolidBodyNearlyIncompressible(fem.NeoHooke(mu=2.5), field, bulk=5000.0)
rng = np.random.default_rng(0)
field[0].values[:] = 0.05 * rng.standard_normal(field[0].values.shape)
setup = time.perf_counter() - t0
def med(fn):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter(); fn(); ts.append(time.perf_counter() - t)
    return float(np.median(ts))
solid.assemble.vector(); solid.assemble.matrix()                            # warm-up
vec = med(lambda: solid.assemble.vector(field))
mat = med(lambda: solid.assemble.matrix(field))
K = solid.assemble.matrix(field)
print(json.dumps({"cells": cells, "tets": int(tet.ncells), "points": int(len(q.weights)),
                  "u_dofs": int(field[0].values.size), "cell_dofs": 2 * int(tet.ncells),
                  "nnz": int(K.nnz), "setup_s": setup, "residual_s": vec, "jacobian_s": mat,
                  "felupe": fem.__version__, "numpy": np.__version__}))
'''


def felupe_python(install=True):
    """An interpreter that imports felupe: ours, else the peer venv (made if missing)."""
    try:
        import felupe  # noqa: F401
        return sys.executable
    except ImportError:
        pass
    py = os.path.join(PEER_VENV, "bin", "python")
    if os.path.exists(py) and subprocess.run([py, "-c", "import felupe"], capture_output=True).returncode == 0:
        return py
    if not install:
        return None
    print(f"making {PEER_VENV} with {FELUPE} (once)", flush=True)
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", PEER_VENV], check=True)
    pins = [FELUPE, f"numpy=={np.__version__}"]
    r = subprocess.run([py, "-m", "pip", "install", "-q"] + pins, capture_output=True, text=True)
    if r.returncode != 0:   # our numpy may not exist for that interpreter: let pip choose
        subprocess.run([py, "-m", "pip", "install", "-q", FELUPE], check=True)
    return py


def felupe(py, cells, repeat):
    r = subprocess.run([py, "-c", _FELUPE_WORKER, json.dumps([list(cells), repeat, list(BOX)])],
                       capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"FElupe worker failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def slab_run(cells=(40, 4, 4), end="30 min"):
    """The 3-step slab run as a user starts it; seconds per step and its split (run.json)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "cellmig.cli", "run", os.path.join(ROOT, "configs", "slab_strip.yaml"),
               "-o", tmp, "--set", f"domain.cells=[{','.join(map(str, cells))}]", "--set", f"time.end={end}",
               "--set", "output.fields=false", "-q"]
        env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-3000:])
        seg = json.load(open(os.path.join(tmp, "run.json")))["segments"][-1]
    tm = seg["timing"]
    return {"cells": list(cells), "steps": seg["steps"], "newton": seg["newton_iterations"],
            "process_wall_s": wall, "wall_s": seg["wall_seconds"], "per_step_s": seg["wall_seconds"] / seg["steps"],
            "assembly_s": tm["assembly_seconds"], "factorisation_s": tm["factorisation_seconds"],
            "linear_solve_s": tm["linear_solve_seconds"]}


def chart(rows, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7.5, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_axes([0.1, 0.14, 0.62, 0.76])
    labels = [r["key"] for r in rows]
    x = np.arange(len(rows))
    series = [("issue 11 (27-pt rule)", lambda r: r.get("issue_total_s"), "0.75"),
              (f"start ({BASELINE['commit']})", lambda r: r.get("baseline_total_s"), "0.5"),
              ("now", lambda r: r["ours"]["residual_s"] + r["ours"]["jacobian_s"], "C0"),
              ("FElupe u–p–J", lambda r: (r["felupe"]["residual_s"] + r["felupe"]["jacobian_s"])
               if r.get("felupe") else None, "C3")]
    wd = 0.2
    for i, (name, fn, col) in enumerate(series):
        vals = [fn(r) for r in rows]
        xs = [xi + (i - 1.5) * wd for xi, v in zip(x, vals) if v]
        ax.bar(xs, [v for v in vals if v], wd, label=name, color=col)
    ax.set_xticks(x, [f"{k}\n{r['ours']['dofs']} unknowns" for k, r in zip(labels, rows)])
    ax.set_yscale("log")
    ax.set_ylabel("residual + Jacobian [s] (median)")
    ax.set_title("3D slab, P2 tets, 14-point rule, 1 rank")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.savefig(path, dpi=110)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", nargs="+", default=["40,4,4", "80,6,6"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--run", action="store_true", help="also time the 3-step slab run at [40,4,4]")
    ap.add_argument("--quick", action="store_true", help="[8,1,1] and [16,2,2], 2 repeats, FElupe only if importable")
    ap.add_argument("--no-felupe", action="store_true")
    ap.add_argument("--no-install", action="store_true", help="do not make the FElupe venv")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "slab_kernels.json"))
    ap.add_argument("--png", default=None)
    a = ap.parse_args(argv)
    cells_list = [[8, 1, 1], [16, 2, 2]] if a.quick else [[int(c) for c in s.split(",")] for s in a.cells]
    repeat = 2 if a.quick else a.repeat
    py = None if a.no_felupe else felupe_python(install=not (a.quick or a.no_install))
    rows = []
    for cells in cells_list:
        key = ",".join(map(str, cells))
        me = ours(cells, repeat)
        row = {"key": key, "ours": me}
        base = BASELINE.get(key)
        if base:
            row["baseline_total_s"] = base["residual_s"] + base["jacobian_s"]
            row["speedup_vs_baseline"] = row["baseline_total_s"] / (me["residual_s"] + me["jacobian_s"])
        iss = BASELINE["issue"].get(key)
        if iss:
            row["issue_total_s"] = iss["residual_s"] + iss["jacobian_s"]
            row["speedup_vs_issue"] = row["issue_total_s"] / (me["residual_s"] + me["jacobian_s"])
        me["dofs_per_s"] = me["dofs"] / (me["residual_s"] + me["jacobian_s"])
        if py:
            th = felupe(py, cells, repeat)
            th["dofs_per_s"] = th["u_dofs"] / (th["residual_s"] + th["jacobian_s"])
            row["felupe"] = th
            row["ours_per_unknown_vs_felupe"] = me["dofs_per_s"] / th["dofs_per_s"]
            row["jacobian_ratio_felupe_over_ours"] = th["jacobian_s"] / me["jacobian_s"]
        rows.append(row)
        print(f"[{key}] ours: {me['dofs']} unknowns, residual {me['residual_s']:.3f} s, Jacobian {me['jacobian_s']:.3f} s, "
              f"{me['dofs_per_s']:.3g} unknowns/s" + (f"; {row['speedup_vs_baseline']:.2f}x vs start, "
                                                      f"{row['speedup_vs_issue']:.2f}x vs issue" if base else ""), flush=True)
        if row.get("felupe"):
            th = row["felupe"]
            print(f"[{key}] FElupe {th['felupe']}: {th['u_dofs']} u dofs (+{th['cell_dofs']} condensed), vector "
                  f"{th['residual_s']:.3f} s, matrix {th['jacobian_s']:.3f} s, {th['dofs_per_s']:.3g} unknowns/s; "
                  f"ours/FElupe per unknown {row['ours_per_unknown_vs_felupe']:.2f}", flush=True)
    result = {"rows": rows, "baseline": BASELINE, "repeat": repeat, "numpy": np.__version__}
    if a.run and not a.quick:
        result["run"] = slab_run()
        r = result["run"]
        print(f"[run 40,4,4] {r['steps']} steps, {r['newton']} Newton: {r['per_step_s']:.2f} s/step (was "
              f"{BASELINE['run_40,4,4']['per_step_s']:.2f}); assembly {r['assembly_s']:.2f} s, "
              f"factorisation {r['factorisation_s']:.2f} s, solve {r['linear_solve_s']:.2f} s", flush=True)
    write_result(a.out, result, "quick" if a.quick else "full")
    png = a.png or (None if a.quick else os.path.join(os.path.dirname(a.out), "slab_kernels.png"))
    if png:
        chart(rows, png)
    return result


if __name__ == "__main__":
    main()
