"""Cost against size: wall time per step against unknowns, 1D/2D/3D, on 1 and 2 ranks.

    python benchmarks/scaling.py --worker SCENE CELLS STEPS   (prints one JSON line; run
    under mpiexec for 2 ranks). The runner calls it serially and under mpiexec -n 2.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SIZES = {
    "full": {"homogeneous.yaml": ["250", "1000", "4000", "16000"],
             "membrane_strip.yaml": ["[50, 10]", "[100, 20]", "[200, 40]", "[300, 60]"],
             "slab_strip.yaml": ["[10, 1, 1]", "[20, 2, 2]", "[40, 2, 2]", "[40, 4, 4]"]},
    "quick": {"homogeneous.yaml": ["250", "2000"], "membrane_strip.yaml": ["[50, 10]", "[100, 20]"],
              "slab_strip.yaml": ["[10, 1, 1]", "[20, 2, 2]"]},
}
STEPS = 5


def worker(scene, cells, steps):
    from mpi4py import MPI

    from common import CONFIGS
    from cellmig.config import load_config
    from cellmig.simulation import Simulation
    cfg, _ = load_config(os.path.join(CONFIGS, scene), [f"domain.cells={cells}", "time.dt=60 s",
                                                         f"time.end={60 * steps} s", "output.fields=false"])
    sim = Simulation(cfg, None, MPI.COMM_WORLD)
    MPI.COMM_WORLD.Barrier()
    t0 = time.perf_counter()
    info = sim.run()
    MPI.COMM_WORLD.Barrier()
    wall = time.perf_counter() - t0
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps({"scene": scene, "cells": cells, "dofs": int(sim.layout.nglobal),
                          "ranks": MPI.COMM_WORLD.size, "per_step": wall / info["steps"], "newton": info["newton"]}))


def measure(mode: str):
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONPATH=HERE)
    rows = []
    for scene, sizes in SIZES[mode].items():
        for cells in sizes:
            for ranks in (1, 2):
                cmd = ([] if ranks == 1 else ["mpiexec", "-n", "2"]) + [sys.executable, os.path.join(HERE, "scaling.py"),
                                                                        "--worker", scene, cells, str(STEPS)]
                r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1200)
                if r.returncode != 0:
                    rows.append({"scene": scene, "cells": cells, "ranks": ranks, "error": r.stderr[-500:]})
                    continue
                rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return rows


def summarise(rows):
    out = {}
    for scene in sorted({r["scene"] for r in rows}):
        for ranks in (1, 2):
            rr = sorted([r for r in rows if r["scene"] == scene and r["ranks"] == ranks and "per_step" in r],
                        key=lambda r: r["dofs"])
            if len(rr) >= 2:
                d, t = np.log([r["dofs"] for r in rr]), np.log([r["per_step"] for r in rr])
                out[f"{scene} {ranks} rank"] = {"slope": float(np.polyfit(d, t, 1)[0])}
        ser = {r["cells"]: r for r in rows if r["scene"] == scene and r["ranks"] == 1 and "per_step" in r}
        par = {r["cells"]: r for r in rows if r["scene"] == scene and r["ranks"] == 2 and "per_step" in r}
        out[f"{scene} parallel efficiency"] = {c: ser[c]["per_step"] / (2 * par[c]["per_step"]) for c in ser if c in par}
    return out


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for scene, mk in zip(sorted({r["scene"] for r in rows}), "osd"):
        for ranks, ls in ((1, "-"), (2, "--")):
            rr = sorted([r for r in rows if r["scene"] == scene and r["ranks"] == ranks and "per_step" in r],
                        key=lambda r: r["dofs"])
            ax.loglog([r["dofs"] for r in rr], [r["per_step"] for r in rr], mk + ls,
                      label=f"{scene.replace('.yaml', '')}, {ranks} rank{'s' if ranks > 1 else ''}")
    ax.set_xlabel("unknowns")
    ax.set_ylabel("wall time per step [s]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        sys.path.insert(0, HERE)
        worker(sys.argv[2], sys.argv[3], int(sys.argv[4]))
