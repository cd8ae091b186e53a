"""The accuracy-against-speed runner: work–precision, peers, cost against size, the
reduction chain, and where methods fail. Writes JSON and PNG into benchmarks/results/
(or --out) and, for the full set, docs/accuracy-vs-speed.md.

    python benchmarks/run.py            # the full set (under 30 minutes on 2 cores)
    python benchmarks/run.py --quick    # a few minutes; the test suite runs it
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time


HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import failures  # noqa: E402
import peers  # noqa: E402
import scaling  # noqa: E402
import workprecision  # noqa: E402
from common import run_scene  # noqa: E402  (the chain)
from results_io import plain  # noqa: E402




def chain(quick):
    rows = []
    sets = ["time.dt=20 min", "discretisation.degree=2"]
    for scene, cells in (("homogeneous.yaml", "50"), ("membrane_strip.yaml", "[50, 1]"), ("slab_strip.yaml", "[50, 1, 1]")):
        r = run_scene(scene, sets + [f"domain.cells={cells}"] + (["time.end=2 h"] if quick else []))
        rows.append({"scene": scene, "wall": r["wall"], "dofs": r["dofs"], "disp_right": float(r["disp_right"][-1])})
    return rows


def plot_chain(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for r, mk in zip(rows, "osd"):
        ax.semilogx(r["wall"], r["disp_right"], mk, ms=9, label=f"{r['scene'].replace('.yaml', '')} ({r['dofs']} dofs)")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("right edge displacement at the end [μm]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    ap.add_argument("--doc", default=None, help="write the markdown report here (default: docs/ for the full set)")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    res = {"date": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.node()} ({os.cpu_count()} cores, "
           f"{platform.processor() or platform.machine()})", "quick": a.quick}
    step = lambda m: print(f"[bench {time.perf_counter() - t0:6.1f} s] {m}", flush=True)

    step("work-precision")
    res["workprecision"] = []
    for scene, two_d in (("homogeneous.yaml", False), ("gradient_i.yaml", False), ("membrane_strip.yaml", True)):
        if scene == "homogeneous.yaml":   # with the strip's peers at their best and the accuracy-driven runs
            wp = workprecision.homogeneous_with_peers(a.quick, step)
        else:
            wp = workprecision.study(scene, a.quick, two_d)
            wp["speedups"] = workprecision.speedups(wp["rows"])
        res["workprecision"].append(wp)
    workprecision.plot(res["workprecision"], os.path.join(a.out, "workprecision.png"))
    res["peer_fd"] = {"fd_method": res["workprecision"][0]["fd_method"],
                      "tables": res["workprecision"][0]["peer_tables"]}
    for wp in res["workprecision"]:
        wp.pop("_ref_run")

    step("peer (b): scikit-fem membrane assembly")
    n = 60 if a.quick else 250
    sk, me = peers.skfem_membrane_assembly(n), peers.ours_membrane_assembly(n)
    res["peer_skfem"] = {"skfem": sk, "ours": me,
                         "ratio": (sk["residual_s"] + sk["jacobian_s"]) / (me["residual_s"] + me["jacobian_s"])}

    step("cost against size")
    rows = scaling.measure("quick" if a.quick else "full")
    res["scaling"] = {"rows": rows, "summary": scaling.summarise(rows)}
    scaling.plot(rows, os.path.join(a.out, "scaling.png"))

    step("reduction chain")
    res["chain"] = chain(a.quick)
    plot_chain(res["chain"], os.path.join(a.out, "chain.png"))

    step("where methods fail")
    res["failures"] = {name: getattr(failures, name)(a.quick) for name in
                       ("crank_nicolson", "explicit_diffusion", "newton_line_search", "mixed_pairs", "runaway",
                        "coarse_boundary_layer")}
    res["wall_total_s"] = time.perf_counter() - t0
    res = plain(res)
    name = "accuracy_quick.json" if a.quick else "accuracy.json"
    with open(os.path.join(a.out, name), "w") as fh:
        json.dump(res, fh, indent=1)
    doc = a.doc or (None if a.quick else os.path.join(os.path.dirname(HERE), "docs", "accuracy-vs-speed.md"))
    if doc:
        import report
        with open(doc, "w") as fh:
            fh.write(report.markdown(res, os.path.relpath(a.out, os.path.dirname(doc))))
    step(f"done: {os.path.join(a.out, name)}")
    return res


if __name__ == "__main__":
    main()
