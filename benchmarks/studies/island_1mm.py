"""configs/island_1mm.yaml on 2 ranks: wall time, and its edge displacements against a run at
another cell size (the mesh-convergence check of the scene).

    python benchmarks/studies/island_1mm.py [--sizes 6,3] [--end "8 h"] [--ranks 2] [--out results/island_1mm.json]

Each size is one `cellmig run` under mpiexec; the edge displacements (disp_left, disp_right,
x_centroid at the end, from history.csv) of the coarser runs are compared with the finest
one. With P1 elements the error of the finer of two sizes h and h/2 is ~ |d(h) − d(h/2)| / 3.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
ROOT = os.path.dirname(HERE)


def run(cell, end, ranks, out):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONPATH=ROOT)
    cmd = ["mpiexec", "-n", str(ranks), sys.executable, "-m", "cellmig.cli", "run",
           os.path.join(ROOT, "configs", "island_1mm.yaml"), "-o", out, "-q",
           "--set", f"domain.cell_size={cell} um", "--set", f"time.end={end}",
           "--set", "output.fields=false", "--set", "output.figures=false"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    rows = list(csv.DictReader(open(os.path.join(out, "history.csv"))))
    last = rows[-1]
    info = json.load(open(os.path.join(out, "run.json")))
    return {"cell_um": cell, "wall_s": wall, "steps": int(last["step"]), "t_end_s": float(last["t"]),
            "disp_left": float(last["disp_left"]), "disp_right": float(last["disp_right"]),
            "x_centroid": float(last["x_centroid"]), "unknowns": info.get("solver", {}).get("choice", {}).get("unknowns"),
            "solver": info.get("solver")}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="6,3")
    ap.add_argument("--end", default="8 h")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "island_1mm.json"))
    a = ap.parse_args()
    res = []
    for c in [float(x) for x in a.sizes.split(",")]:
        out = f"/tmp/island_1mm_{c:g}um_{a.end.replace(' ', '')}_{os.getpid()}"
        res.append(run(c, a.end, a.ranks, out))
        print(json.dumps({k: v for k, v in res[-1].items() if k != "solver"}), flush=True)
    fine = min(res, key=lambda r: r["cell_um"])
    for r in res:
        r["vs_finest"] = {k: abs(r[k] - fine[k]) / max(abs(fine[k]), 1e-12) for k in ("disp_left", "disp_right")}
    sys.path.insert(0, HERE)
    from common import write_result
    write_result(a.out, {"config": "configs/island_1mm.yaml", "end": a.end, "ranks": a.ranks, "runs": res})
