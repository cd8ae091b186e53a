"""Ensembles: one sweep run serially, on `-j 2` local workers and under
`mpiexec -n 3 python -m mpi4py.futures`, each as the whole `cellmig sweep` process a user
starts; wall times against the serial one, and whether every point's history.csv and
profile.csv are byte for byte those of the serial sweep.

    flock /tmp/cellmig-cpu.lock python benchmarks/studies/ensemble.py     # the paper's Fig. 5 sweep, 8 points
    python benchmarks/studies/ensemble.py --quick                          # 4 tiny points; the test suite runs it

Prints a table and writes ensemble.json (ensemble_quick.json) into benchmarks/results/ (or --out).
"""
from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
ROOT = os.path.dirname(HERE)
ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
           OMPI_MCA_rmaps_base_oversubscribe="1",
           PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))

# the paper's Fig. 5 (right) sweep as configs/sweep_xi.yaml has it (P1, 250 cells, dt 60 s, 8 h),
# with every output a user gets (fields, checkpoints, figures)
FULL = {"config": "sweep_xi.yaml", "sets": [], "param": "model.traction.xi=" + ",".join(f"{x} Pa" for x in range(1, 9))}
QUICK = {"config": "sweep_xi.yaml",
         "sets": ["domain.cells=40", "time.end=20 min", "output.fields=false", "output.figures=false"],
         "param": "model.traction.xi=2 Pa,4 Pa,6 Pa,8 Pa"}


def sweep(folder, spec, jobs=None, mpi=0):
    """Wall seconds of one whole `cellmig sweep` process and its exit status."""
    cmd = [sys.executable, "-m", "cellmig", "sweep", os.path.join(ROOT, "configs", spec["config"]), "-o", folder,
           "--param", spec["param"]]
    for s in spec["sets"]:
        cmd += ["--set", s]
    if jobs:
        cmd += ["-j", str(jobs)]
    if mpi:
        cmd = ["mpiexec", "-n", str(mpi), sys.executable, "-m", "mpi4py.futures"] + cmd[1:]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=1800)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return wall, " ".join(os.path.relpath(c, ROOT) if c.startswith(ROOT) else c for c in cmd)


def _summary(folder):
    with open(os.path.join(folder, "summary.csv"), newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(fh)]


def differences(folder, ref) -> list[str]:
    """What differs from the serial sweep: every point's history.csv and profile.csv bytes,
    summary.csv less its wall times."""
    out = []
    a, b = _summary(folder), _summary(ref)
    if a != b:
        out.append("summary.csv")
    for row in b:
        for name in ("history.csv", "profile.csv"):
            pa, pb = os.path.join(folder, row["point"], name), os.path.join(ref, row["point"], name)
            if not os.path.exists(pa) or open(pa, "rb").read() != open(pb, "rb").read():
                out.append(f"{row['point']}/{name}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--mpi", type=int, default=3, help="processes of the mpi4py.futures run (0: leave it out)")
    a = ap.parse_args(argv)
    spec = QUICK if a.quick else FULL
    os.makedirs(a.out, exist_ok=True)
    work = tempfile.mkdtemp(prefix="cellmig-ensemble-")
    try:
        modes = [("serial", {}), (f"-j {a.jobs}", {"jobs": a.jobs})]
        if a.mpi:
            modes.append((f"mpiexec -n {a.mpi} mpi4py.futures", {"mpi": a.mpi}))
        rows = []
        for mode, kw in modes:
            folder = os.path.join(work, mode.replace(" ", "_"))
            wall, cmd = sweep(folder, spec, **kw)
            rows.append({"mode": mode, "command": cmd.replace(folder, "DIR"), "wall_s": round(wall, 3)})
            rows[-1]["_folder"] = folder
        ref = rows[0]["_folder"]
        for r in rows:
            r["ratio_to_serial"] = round(r["wall_s"] / rows[0]["wall_s"], 3)
            r["differences"] = differences(r.pop("_folder"), ref) if r["mode"] != "serial" else []
            r["identical"] = not r["differences"]
        npoints = len(spec["param"].split("=", 1)[1].split(","))
        res = {"quick": a.quick, "points": npoints,
               "config": spec["config"], "sets": spec["sets"], "param": spec["param"], "runs": rows}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{npoints}-point sweep of configs/{spec['config']} {' '.join(spec['sets'])}")
    print(f"{'mode':<30} {'wall [s]':>9} {'/ serial':>9}  identical to serial")
    for r in rows:
        print(f"{r['mode']:<30} {r['wall_s']:9.2f} {r['ratio_to_serial']:9.3f}  "
              f"{'yes' if r['identical'] else 'NO: ' + ', '.join(r['differences'])}")
    path = os.path.join(a.out, "ensemble_quick.json" if a.quick else "ensemble.json")
    sys.path.insert(0, HERE)
    from common import write_result
    write_result(path, res)
    print(path)
    return res


if __name__ == "__main__":
    main()
