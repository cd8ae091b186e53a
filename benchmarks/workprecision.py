"""Work–precision: error in the edge positions over time against wall time.

Configurations: the paper's scheme (P1, backward Euler, fixed steps) over mesh and step
refinements, P2 with BDF2 (fixed), and P2 with adaptive BDF2 at several tolerances. The
reference is a much finer P2/BDF2 run; its own error is estimated by Richardson
extrapolation against the next coarser reference (BDF2 and P2: order 2 in time dominates).
"""
from __future__ import annotations


from common import edge_error, profile_error, run_scene


def configurations(quick: bool, two_d: bool = False):
    if two_d:   # the membrane rectangle: the same refinements, fewer of them (2D costs more)
        if quick:
            return [(50, 600)], [(25, 600)], [(25, 1e-3)], (50, 120)
        return [(50, 600), (125, 60), (250, 15)], [(25, 600), (50, 120)], [(25, 1e-3), (50, 1e-4)], (200, 30)
    if quick:
        paper = [(100, 600), (200, 300)]
        bdf = [(25, 600), (50, 300)]
        adapt = [(25, 1e-3), (50, 1e-4)]
        ref = (100, 60)
    else:
        # backward Euler's error ≈ 6e-5 per second of step here: 1e-4 needs dt ≈ 1.5 s
        paper = [(n, dt) for n, dt in ((100, 600), (250, 60), (400, 15), (800, 5), (1600, 1.5))]
        bdf = [(n, dt) for n, dt in ((25, 600), (50, 300), (50, 120), (100, 60), (200, 30))]
        adapt = [(n, tol) for n, tol in ((25, 1e-3), (50, 1e-4), (100, 1e-5), (200, 1e-6))]
        ref = (800, 5)
    return paper, bdf, adapt, ref


def study(scene: str, quick: bool, two_d: bool = False):
    paper, bdf, adapt, (nref, dtref) = configurations(quick, two_d)
    cells = (lambda n: f"[{n}, 1]") if two_d else (lambda n: str(n))
    ref = run_scene(scene, [f"domain.cells={cells(nref)}", "discretisation.degree=2", "time.method=bdf", f"time.dt={dtref} s"])
    coarse = run_scene(scene, [f"domain.cells={cells(nref // 2)}", "discretisation.degree=2", "time.method=bdf",
                               f"time.dt={2 * dtref} s"])
    ref_err = edge_error(coarse, ref) / 3.0            # Richardson, order 2: e(ref) ≈ |ref − coarse| / (2² − 1)
    rows = []

    def add(kind, label, r):
        rows.append({"kind": kind, "label": label, "wall": r["wall"], "steps": r["steps"], "dofs": r["dofs"],
                     "edge_error": edge_error(r, ref), "profile_error": profile_error(r, ref)})

    for n, dt in paper:
        add("P1 BE fixed (paper)", f"P1 n={n} dt={dt}s", run_scene(scene, [f"domain.cells={cells(n)}", f"time.dt={dt} s"]))
    for n, dt in bdf:
        add("P2 BDF2 fixed", f"P2 n={n} dt={dt}s",
            run_scene(scene, [f"domain.cells={cells(n)}", "discretisation.degree=2", "time.method=bdf", f"time.dt={dt} s"]))
    for n, tol in adapt:
        add("P2 BDF2 adaptive", f"P2 n={n} tol={tol:g}",
            run_scene(scene, [f"domain.cells={cells(n)}", "discretisation.degree=2", "time.method=bdf", "time.adaptive=true",
                              f"time.atol={tol}", f"time.rtol={tol}", "time.dt=10 s", "time.dt_max=1 h"]))
    return {"scene": scene, "reference": {"cells": cells(nref), "dt": dtref, "wall": ref["wall"], "estimated_error": ref_err},
            "rows": rows, "_ref_run": ref}


def speedups(rows, targets=(1e-3, 1e-4, 1e-5)):
    """At each target error: the cheapest paper-scheme run and the cheapest run of all that reach it."""
    out = {}
    for tgt in targets:
        ok = [r for r in rows if r["edge_error"] <= tgt]
        paper = [r for r in ok if r["kind"].startswith("P1 BE")]
        best = min(ok, key=lambda r: r["wall"]) if ok else None
        pbest = min(paper, key=lambda r: r["wall"]) if paper else None
        extrapolated = False
        if best and not pbest:
            # the paper's scheme did not reach the target within the runner's budget: extrapolate from
            # its finest run, backward Euler's error ∝ Δt and cost ∝ number of steps (a lower bound:
            # the mesh would have to be refined too)
            runs = [r for r in rows if r["kind"].startswith("P1 BE")]
            fin = min(runs, key=lambda r: r["edge_error"]) if runs else None
            if fin and fin["edge_error"] > 0:
                pbest = {"label": f"extrapolated from {fin['label']}", "wall": fin["wall"] * fin["edge_error"] / tgt}
                extrapolated = True
        out[f"{tgt:g}"] = {"best": best and best["label"], "best_wall": best and best["wall"],
                           "paper": pbest and pbest["label"], "paper_wall": pbest and pbest["wall"],
                           "speedup": (pbest["wall"] / best["wall"]) if (best and pbest) else None,
                           "extrapolated": extrapolated}
    return out


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 4.2), squeeze=False)
    for ax, res in zip(axes[0], results):
        kinds = sorted({r["kind"] for r in res["rows"]})
        for k, mk in zip(kinds, "osd^v"):
            rr = [r for r in res["rows"] if r["kind"] == k]
            ax.loglog([r["wall"] for r in rr], [r["edge_error"] for r in rr], mk + "-", label=k)
        ax.axhline(res["reference"]["estimated_error"], color="gray", ls=":", label="reference error (est.)")
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("max relative error of edge displacements")
        ax.set_title(res["scene"])
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
