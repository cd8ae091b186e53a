"""The benchmark suite's driver: it runs every suite member and writes docs/accuracy-vs-speed.md
whole, every section from a member's result file (benchmarks/results/<member>.json).

    python benchmarks/run.py                    # every member, full (about 40 minutes on 2 cores)
    python benchmarks/run.py --quick            # every member small, into --out (a couple of minutes)
    python benchmarks/run.py --only default_run # one member measured again, the doc re-made whole
    python benchmarks/run.py --render           # the doc from the kept result files, nothing measured

Members (each `main(argv)` with --quick/--out returning its result, and `markdown(result)`):
default_run (issue 12's speed bars: the default run against the numpy peer, `--accuracy 1e-5`),
fd_front (FD + solve_ivp at its best, the accuracy-driven runs), accuracy (work–precision on
three scenes with the peers, scikit-fem assembly, cost against size, the reduction chain, where
methods fail). One-off investigations are in benchmarks/studies/ (benchmarks/README.md).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import default_run  # noqa: E402
import failures  # noqa: E402
import fd_front  # noqa: E402
import peers  # noqa: E402
import report  # noqa: E402
import scaling  # noqa: E402
import workprecision  # noqa: E402
from common import TIMING_RULE, machine_line, membrane_assembly, run_scene, write_result  # noqa: E402

DOC = os.path.join(os.path.dirname(HERE), "docs", "accuracy-vs-speed.md")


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


def measure_accuracy(argv):
    """The accuracy member: work–precision, the scikit-fem peer, cost against size, the chain,
    where methods fail."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    figs = os.path.dirname(a.out)
    t0 = time.perf_counter()
    res = {"quick": a.quick}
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
    workprecision.plot(res["workprecision"], os.path.join(figs, "workprecision.png"))
    res["peer_fd"] = {"fd_method": res["workprecision"][0]["fd_method"],
                      "tables": res["workprecision"][0]["peer_tables"]}
    step("peer (b): scikit-fem membrane assembly")
    n = 60 if a.quick else 250
    from mpi4py import MPI
    sk = peers.skfem_membrane_assembly(n)
    me = {k: v for k, v in membrane_assembly(n, 3, comm=MPI.COMM_SELF, length=500.0).items()
          if k in ("dofs", "residual_s", "jacobian_s")}
    res["peer_skfem"] = {"skfem": sk, "ours": me,
                         "ratio": (sk["residual_s"] + sk["jacobian_s"]) / (me["residual_s"] + me["jacobian_s"])}
    step("cost against size")
    rows = scaling.measure("quick" if a.quick else "full")
    res["scaling"] = {"rows": rows, "summary": scaling.summarise(rows)}
    scaling.plot(rows, os.path.join(figs, "scaling.png"))
    step("reduction chain")
    res["chain"] = chain(a.quick)
    plot_chain(res["chain"], os.path.join(figs, "chain.png"))
    step("where methods fail")
    res["failures"] = {name: getattr(failures, name)(a.quick) for name in
                       ("crank_nicolson", "explicit_diffusion", "newton_line_search", "mixed_pairs", "runaway",
                        "coarse_boundary_layer")}
    res["wall_total_s"] = time.perf_counter() - t0
    return write_result(a.out, res)


# name: (measure(argv) -> result, markdown(result) -> list of lines); the doc's order
MEMBERS = {
    "default_run": (default_run.main, default_run.markdown),
    "fd_front": (fd_front.main, fd_front.markdown),
    "accuracy": (measure_accuracy, None),
}


def result_path(out, name, quick):
    return os.path.join(out, f"{name}_quick.json" if quick else f"{name}.json")


def render(results: dict, figdir: str) -> str:
    """docs/accuracy-vs-speed.md from the members' results: a header, then each member's sections."""
    L = ["# Accuracy against speed", "",
         "Made whole by `python benchmarks/run.py` (benchmarks/README.md); no section is written by hand. "
         "Where each member's numbers were measured:", ""]
    L += [f"- {name}: {machine_line(res)}" if res else f"- {name}: not measured yet" for name, res in results.items()]
    L += ["", "Times: " + TIMING_RULE + " Unless a section says \"whole process\", a time is the time "
          "integration alone (no output). A shared 2-core machine: read ratios, not digits. The measurements "
          "that explain these numbers (what moved them, profiles) are in docs/speed-notes.md.", ""]
    for name, res in results.items():
        if not res:
            continue
        md = MEMBERS[name][1]
        L += md(res) if md else report.markdown(res, figdir).split("\n")
    return "\n".join(L).rstrip("\n") + "\n"


def load(out, quick):
    results = {}
    for name in MEMBERS:
        p = result_path(out, name, quick)
        results[name] = json.load(open(p)) if os.path.exists(p) else None
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="every member small (a couple of minutes)")
    ap.add_argument("--out", default=os.path.join(HERE, "results"), help="the result files' folder")
    ap.add_argument("--doc", default=None, help="the report (default: docs/accuracy-vs-speed.md for a full run; "
                                               "a quick run writes one only when asked)")
    ap.add_argument("--only", nargs="*", choices=list(MEMBERS), help="measure only these members")
    ap.add_argument("--render", action="store_true", help="measure nothing: the doc from the kept results")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    if not a.render:
        for name in a.only or MEMBERS:
            print(f"[bench {time.perf_counter() - t0:6.1f} s] {name}", flush=True)
            MEMBERS[name][0](["--out", result_path(a.out, name, a.quick)] + (["--quick"] if a.quick else []))
    doc = a.doc or (None if a.quick else DOC)
    if doc:
        with open(doc, "w") as fh:
            fh.write(render(load(a.out, a.quick), os.path.relpath(a.out, os.path.dirname(os.path.abspath(doc)))))
        print(f"[bench {time.perf_counter() - t0:6.1f} s] wrote {doc}", flush=True)
    return load(a.out, a.quick)


if __name__ == "__main__":
    main()
