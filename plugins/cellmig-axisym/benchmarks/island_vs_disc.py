"""The axisymmetric island against the 2D membrane disc of the same radius (homogeneous).

Edge radius at 1, 4, 8 h (history.csv x_max: the radius r(R0) of the island, the largest x
of the disc's boundary nodes) and σ_rr at the centre at the end (profile.csv: the island's
row at R = 0; the disc's σ_xx at its midline point (0, 0), = σ_rr there by symmetry), with
the wall time of each run (run.json). Every run is a `cellmig run` of the plugin's configs
with the cell size (and end time) set on the command line.

    python island_vs_disc.py [--quick] [--disc 10,5] [--island 2,1] [--out DIR] [--lock FILE] [--json FILE]

The issue's bars (finest island against finest disc): edge radius within 0.5 % at 1, 4 and
8 h, σ_rr at the centre within 1 %; the script exits 1 when either is missed and writes the
numbers, the bars and the cost ratio to --json (default: results.json beside it for a full
run, none for --quick).

--quick: 1 h, island at 4 μm, disc at 20 μm (a minute). Needs cellmig-axisym installed.
On a shared machine: --lock /tmp/cellmig-cpu.lock (each run in the lock, not the whole study).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(HERE, "configs")
EDGE_BAR, CENTRE_BAR = 0.005, 0.01      # relative: the issue's agreement


def run(config: str, out: str, cell: float, end_h: float, lock: str | None = None) -> dict:
    cmd = (["flock", lock] if lock else []) + [sys.executable, "-m", "cellmig.cli", "run", os.path.join(CONFIGS, config), "-o", out, "-q",
           "--set", f"domain.cell_size={cell} um", "--set", f"time.end={end_h} h", "--set", "output.fields=false"]
    subprocess.run(cmd, check=True)
    rows = list(csv.DictReader(open(os.path.join(out, "history.csv"))))
    edge = {round(float(r["t"]) / 3600.0, 6): float(r["x_max"]) for r in rows}
    prof = list(csv.DictReader(open(os.path.join(out, "profile.csv"))))
    centre = min(prof, key=lambda r: abs(float(r["X"])))
    wall = json.load(open(os.path.join(out, "run.json")))["wall_seconds"]
    return {"edge": edge, "sigma_centre": float(centre["sigma_xx"]), "wall": float(wall), "cell": cell}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--disc", default=None, help="disc cell sizes in um, comma separated (default 10,5)")
    ap.add_argument("--island", default=None, help="island cell sizes in um (default 2,1)")
    ap.add_argument("--out", default="runs/island_vs_disc")
    ap.add_argument("--lock", default=None, help="run each run under `flock LOCK` (a shared machine)")
    ap.add_argument("--json", default=None, help="where to write the results (default: results.json here, full runs)")
    a = ap.parse_args(argv)
    end = 1.0 if a.quick else 8.0
    times = [1.0] if a.quick else [1.0, 4.0, 8.0]
    discs = [float(c) for c in (a.disc or ("20" if a.quick else "10,5")).split(",")]
    islands = [float(c) for c in (a.island or ("4" if a.quick else "2,1")).split(",")]
    res = {}
    for kind, cfg, cells in (("island", "island_homogeneous.yaml", islands), ("disc", "disc_homogeneous.yaml", discs)):
        for c in cells:
            res[(kind, c)] = run(cfg, os.path.join(a.out, f"{kind}_{c:g}um"), c, end, a.lock)
    print(f"{'run':16s} {'wall [s]':>9s} " + " ".join(f"{'r_edge ' + f'{t:g}h':>12s}" for t in times)
          + f" {'sigma_c [kPa]':>14s}")
    for (kind, c), r in res.items():
        print(f"{kind + f' {c:g} um':16s} {r['wall']:9.2f} " + " ".join(f"{r['edge'][t]:12.4f}" for t in times)
              + f" {r['sigma_centre']:14.5f}")
    ref_i, ref_d = res[("island", min(islands))], res[("disc", min(discs))]
    worst = 0.0
    for t in times:
        d = abs(ref_i["edge"][t] / ref_d["edge"][t] - 1.0)
        worst = max(worst, d)
        print(f"edge radius at {t:g} h: island {ref_i['edge'][t]:.4f}, disc {ref_d['edge'][t]:.4f} um, "
              f"relative difference {100 * d:.3f} %")
    ds = abs(ref_i["sigma_centre"] / ref_d["sigma_centre"] - 1.0)
    print(f"sigma_rr at the centre: island {ref_i['sigma_centre']:.5f}, disc {ref_d['sigma_centre']:.5f} kPa, "
          f"relative difference {100 * ds:.3f} %")
    print(f"cost: island {ref_i['wall']:.2f} s, disc {ref_d['wall']:.2f} s (ratio {ref_d['wall'] / ref_i['wall']:.1f})")
    ok = worst <= EDGE_BAR and ds <= CENTRE_BAR
    print(f"bars: edge radius <= {100 * EDGE_BAR:g} %, sigma_rr(0) <= {100 * CENTRE_BAR:g} %: {'met' if ok else 'MISSED'}")
    path = a.json or (None if a.quick else os.path.join(os.path.dirname(os.path.abspath(__file__)), "results.json"))
    if path:
        out = {"runs": [{"kind": k, "cell_um": c, "wall_s": r["wall"], "edge_um": {f"{t:g} h": r["edge"][t] for t in times},
                         "sigma_centre_kPa": r["sigma_centre"]} for (k, c), r in res.items()],
               "edge_rel_diff": {f"{t:g} h": abs(ref_i["edge"][t] / ref_d["edge"][t] - 1.0) for t in times},
               "sigma_centre_rel_diff": ds, "cost_ratio": ref_d["wall"] / ref_i["wall"],
               "bars": {"edge": EDGE_BAR, "sigma_centre": CENTRE_BAR}, "met": ok}
        with open(path, "w") as fh:
            json.dump(out, fh, indent=1)
    return worst, ds, ok


if __name__ == "__main__":
    sys.exit(0 if main()[2] else 1)
