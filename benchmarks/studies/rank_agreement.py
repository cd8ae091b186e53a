"""1, 2 and 3 ranks give the same answer: the membrane and the slab, run on each, compared.

    python benchmarks/studies/rank_agreement.py [--quick] [--ranks 1,2,3] [--out benchmarks/results/rank_agreement.json]

Each scene is run as a user runs it (`mpiexec -n R cellmig run CONFIG`, its default solvers:
direct below CELLMIG_DIRECT_MAX_DOFS' threshold, iterative above it on several ranks, see
docs/solvers.md), 3 ranks oversubscribed on this 2-core machine. history.csv (every step's
summary) and profile.csv (the final midline profile) of each rank count are compared with
the 1-rank run, column by column: max |a − b| / max(max |a|, 1) over the column (in μm,
kPa: a column of round-off, such as the centroid of a symmetric scene, is measured against
1 μm; the solver's counters, newton_its, and the positions of the extremes, which ties
between mirror-image points make partition-dependent, left out of the bar but kept in the
JSON). The issue's bar: ≤ 1e-8 for every column of every scene.
`--quick`: small meshes and 2 steps (the machinery; tested in tests/test_benchmarks.py).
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

from common import write_result  # noqa: E402

BAR = 1e-8
QUIET = ["output.figures=false", "output.fields=false", "accuracy.estimate=false"]
# (label, config, sets): the membrane at its own mesh and at a 4× finer one (5e4 unknowns),
# the slab's 3-step run at [40, 4, 4]
SCENES = [
    ("membrane [125, 4]", "membrane_strip.yaml", ["time.end=30 min"]),
    ("membrane [500, 24]", "membrane_strip.yaml",
     ["domain.cells=[500, 24]", "time.end=10 min"]),
    ("slab [40, 4, 4]", "slab_strip.yaml", ["domain.cells=[40, 4, 4]", "time.end=30 min"]),
]
QUICK = [
    ("membrane [40, 2]", "membrane_strip.yaml", ["domain.cells=[40, 2]", "time.end=2 min"]),
    ("slab [10, 2, 2]", "slab_strip.yaml", ["domain.cells=[10, 2, 2]", "time.end=20 min"]),
]
# the solver's counters, and where an extreme lies: on a symmetric scene a maximum is taken
# at mirror-image points alike, and which one a rank reports first is not an answer (not
# yet tie-broken in cellmig/model/diagnostics.py: benchmarks/results/rank_agreement.json keeps them)
IGNORED = {"newton_its"}
LOCATIONS = {"sigma_xx_max_x", "sigma_xx_max_y", "sigma_xx_min_x", "sigma_xx_min_y", "propulsive_traction_max_x",
             "propulsive_traction_max_y"}


def _env():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    return env


def run(config: str, sets: list[str], ranks: int, out: str) -> float:
    cmd = ([] if ranks == 1 else ["mpiexec", "-n", str(ranks)]) + [
        sys.executable, "-m", "cellmig", "run", os.path.join(ROOT, "configs", config), "-o", out, "-q"]
    for s in QUIET + sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=1800)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    return time.perf_counter() - t0


def table(path: str) -> tuple[list[str], np.ndarray]:
    rows = list(csv.reader(open(path)))
    return rows[0], np.array([[float(x) if x not in ("", None) else np.nan for x in r] for r in rows[1:]])


def differences(a_dir: str, b_dir: str) -> dict:
    """Per file and column: max |a − b| / max(max |a|, 1) (NaN on both sides: equal)."""
    out = {}
    for f in ("history.csv", "profile.csv"):
        ha, A = table(os.path.join(a_dir, f))
        hb, B = table(os.path.join(b_dir, f))
        if ha != hb or A.shape != B.shape:
            out[f] = {"*": float("inf")}
            continue
        cols = {}
        for j, name in enumerate(ha):
            if name in IGNORED:
                continue
            a, b = A[:, j], B[:, j]
            same_nan = np.isnan(a) == np.isnan(b)
            if not same_nan.all():
                cols[name] = float("inf")
                continue
            ok = ~np.isnan(a)
            scale = max(float(np.max(np.abs(a[ok]))) if ok.any() else 0.0, 1.0)
            d = float(np.max(np.abs(a[ok] - b[ok]))) if ok.any() else 0.0
            cols[name] = d / scale
        out[f] = cols
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--ranks", default="1,2,3")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    ranks = [int(x) for x in a.ranks.split(",")]
    out_path = a.out or os.path.join(HERE, "results", "rank_agreement_quick.json" if a.quick else "rank_agreement.json")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, config, sets in (QUICK if a.quick else SCENES):
            dirs, walls = {}, {}
            for n in ranks:
                dirs[n] = os.path.join(tmp, f"{len(rows)}_{n}")
                walls[n] = run(config, sets, n, dirs[n])
            info = json.load(open(os.path.join(dirs[ranks[0]], "run.json")))
            unknowns = (info.get("mesh") or {}).get("unknowns")
            for n in ranks[1:]:
                d = differences(dirs[ranks[0]], dirs[n])
                worst_col, worst = max(((f"{f}:{c}", v) for f, cols in d.items() for c, v in cols.items()
                                        if c not in LOCATIONS), key=lambda kv: kv[1])
                rows.append({"scene": label, "config": config, "sets": sets, "unknowns": unknowns,
                             "ranks": n, "against": ranks[0], "largest": worst, "column": worst_col,
                             "wall": walls[n], "wall_1": walls[ranks[0]], "columns": d})
                print(f"{label:46s} {n} vs {ranks[0]} ranks: largest relative difference {worst:.1e} ({worst_col}); "
                      f"wall {walls[n]:.1f} s ({walls[ranks[0]]:.1f} s)", flush=True)
    meets = all(r["largest"] <= BAR for r in rows)
    res = {"quick": a.quick, "bar": BAR, "meets_bar": meets, "rows": rows}
    res = write_result(out_path, res)
    print(f"every column within {BAR:g}: {meets} -> {out_path}")
    return res


if __name__ == "__main__":
    main()
