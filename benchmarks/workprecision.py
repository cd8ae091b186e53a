"""Work–precision: error in the edge positions over time against wall time.

Configurations: the paper's scheme (P1, backward Euler, fixed steps) over mesh and step
refinements, P2 with BDF2 (fixed), and P2 with adaptive BDF2 at several tolerances. The
reference is a much finer P2/BDF2 run; its own error is estimated by Richardson
extrapolation against the next coarser reference (BDF2 and P2: order 2 in time dominates).

On the homogeneous strip also (`python benchmarks/workprecision.py`, `--quick`):
- the peers at their best (benchmarks/peers.py): the numpy P1 + backward-Euler solver over
  a grid of (cells, dt), and FD + solve_ivp over a grid of (cells, rtol, atol per
  variable) with the analytic banded Jacobian and the fastest of LSODA/BDF/Radau; each
  error level gets the peer's cheapest run (the Pareto front);
- the accuracy-driven runs `cellmig run --accuracy T`, T = 1e-2 … 1e-5, as whole processes:
  the target against the achieved error (of the chosen discretisation, against the same
  reference) and the cost, beside the cheapest hand-picked configuration at that error
  (its run alone, and as a whole process too).
Error everywhere: the largest relative error of the two edge displacements sampled hourly
over 8 h (common.edge_error). Times: medians of repeats (3 for runs under 2 s). Set
CELLMIG_CPU_LOCK=/tmp/cellmig-cpu.lock to hold the machine's lock around each measurement.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from common import edge_error, once, profile_error, run_scene, timed_run, write_result

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


RUNS = 3


def timed(fn, runs=None):
    """fn's run timed by the one rule (common.TIMING_RULE), RUNS runs."""
    return timed_run(fn, runs or RUNS)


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
        bdf += [(32, 450), (44, 225), (64, 225), (64, 120), (100, 120), (150, 60)]
        adapt = [(n, tol) for n, tol in ((25, 1e-3), (50, 1e-4), (100, 1e-5), (200, 1e-6))]
        ref = (800, 5)
    return paper, bdf, adapt, ref


def study(scene: str, quick: bool, two_d: bool = False):
    paper, bdf, adapt, (nref, dtref) = configurations(quick, two_d)
    cells = (lambda n: f"[{n}, 1]") if two_d else (lambda n: str(n))
    ref = once(lambda: run_scene(scene, [f"domain.cells={cells(nref)}", "discretisation.degree=2", "time.method=bdf",
                                f"time.dt={dtref} s"]))[1]
    coarse = once(lambda: run_scene(scene, [f"domain.cells={cells(nref // 2)}", "discretisation.degree=2", "time.method=bdf",
                                   f"time.dt={2 * dtref} s"]))[1]
    ref_err = edge_error(coarse, ref) / 3.0            # Richardson, order 2: e(ref) ≈ |ref − coarse| / (2² − 1)
    rows = []

    def add(kind, label, sets):
        r = timed(lambda: run_scene(scene, sets))
        rows.append({"kind": kind, "label": label, "wall": r["wall"], "steps": r["steps"], "dofs": r["dofs"],
                     "edge_error": edge_error(r, ref), "profile_error": profile_error(r, ref), "sets": sets})

    for n, dt in paper:
        add("P1 BE fixed (paper)", f"P1 n={n} dt={dt}s", [f"domain.cells={cells(n)}", "discretisation.degree=1",
                                                          "time.method=beuler", f"time.dt={dt} s"])
    for n, dt in bdf:
        add("P2 BDF2 fixed", f"P2 n={n} dt={dt}s",
            [f"domain.cells={cells(n)}", "discretisation.degree=2", "time.method=bdf", f"time.dt={dt} s"])
    for n, tol in adapt:
        add("P2 BDF2 adaptive", f"P2 n={n} tol={tol:g}",
            [f"domain.cells={cells(n)}", "discretisation.degree=2", "time.method=bdf", "time.adaptive=true",
             f"time.atol={tol}", f"time.rtol={tol}", "time.dt=10 s", "time.dt_max=1 h"])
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


def front(rows):
    """The Pareto front: rows no cheaper row beats in error, by wall time."""
    out, best = [], float("inf")
    for r in sorted(rows, key=lambda r: r["wall"]):
        if r["edge_error"] < best:
            out.append(r)
            best = r["edge_error"]
    return out


def cheapest_at(rows, err):
    ok = [r for r in rows if r["edge_error"] <= err]
    return min(ok, key=lambda r: r["wall"]) if ok else None


def p1be_grid(ref, quick: bool, budget: float = 6.0):
    """The numpy P1 + backward-Euler peer over (cells, dt); runs predicted above budget s skipped."""
    import peers
    cells = [50, 100] if quick else [50, 75, 100, 150, 200, 300, 400, 600]
    dts = [600, 120] if quick else [600, 300, 120, 60, 30, 20, 15, 10, 7.5, 5, 3]
    rows = []
    for n in cells:
        for dt in dts:
            if 8 * 3600 / dt * (4e-4 + 2e-6 * n) * 1.6 > budget:   # ≈ 1.6 Newton iterations per step
                continue
            r = timed(lambda: peers.p1be_strip(n, dt))
            rows.append({"kind": "numpy P1 BE (peer)", "label": f"P1BE n={n} dt={dt:g}s", "cells": n, "dt": dt,
                         "wall": r["wall"], "steps": r["steps"], "newton": r["newton"], "dofs": r["dofs"],
                         "edge_error": edge_error(r, ref)})
    return rows


FD_ATOL = {"u 1 um, p 0.01": (1.0, 1e-2), "u 100 um, p 1": (100.0, 1.0)}   # atol = rtol × these


def fd_methods(ref, quick: bool):
    """LSODA (packed band) against BDF and Radau (sparse analytic Jacobian) on the same runs."""
    import peers
    out = []
    for n, rtol in ([(100, 1e-4)] if quick else [(100, 1e-4), (400, 1e-6)]):
        for method in ("LSODA", "BDF", "Radau"):
            r = timed(lambda: peers.fd_strip(n, rtol, method=method))
            out.append({"method": method, "cells": n, "rtol": rtol, "wall": r["wall"], "nfev": r["nfev"],
                        "njev": r["njev"], "edge_error": edge_error(r, ref)})
    return out


def fd_grid(ref, quick: bool, method: str = "LSODA", budget: float = 20.0, cells=None, rtols=None,
            repeats: int = 3):
    """FD + solve_ivp over (cells, rtol, atol per variable). For each mesh and atol scale the
    tolerance is tightened from loose until the error stops falling (the mesh's own error).
    `cells`, `rtols`: another grid (fd_front.py's refined one); `repeats`: of a cheap run."""
    import peers
    if cells is None:
        cells = [50, 100, 200] if quick else [50, 100, 200, 400, 800, 1600, 3200, 6400]
    if rtols is None:
        rtols = [1e-3, 1e-4, 1e-5] if quick else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9]
    rows = []
    for n in cells:
        for name, (cu, cp) in FD_ATOL.items():
            prev = float("inf")
            for rtol in rtols:
                r = timed(lambda: peers.fd_strip(n, rtol, rtol * cu, rtol * cp, method=method), repeats)
                err = edge_error(r, ref) if r["success"] else float("inf")
                rows.append({"kind": f"FD + solve_ivp {method} (peer)", "label": f"FD n={n} rtol={rtol:g} atol={name}",
                             "cells": n, "rtol": rtol, "atol": name, "wall": r["wall"], "nfev": r["nfev"],
                             "njev": r["njev"], "dofs": r["dofs"], "edge_error": err})
                if err > 0.8 * prev or r["wall"] > budget:
                    break
                prev = err
    return rows


def _cli(args, cwd, env):
    """One whole `cellmig run` process, timed (common.once: the clock starts once the lock is held)."""
    wall, p = once(lambda: subprocess.run([sys.executable, "-m", "cellmig", "run", "-q"] + args, cwd=cwd, env=env,
                                          capture_output=True, text=True))
    if p.returncode != 0:
        raise RuntimeError(f"cellmig run {' '.join(args)} failed:\n{p.stdout[-2000:]}{p.stderr[-2000:]}")
    return wall


QUIET_OUT = ["--set", "output.fields=false", "--set", "output.figures=false"]


def accuracy_driven(ref, hand_rows, quick: bool, repeats: int = 3):
    """`cellmig run --accuracy T` (the default scene = the homogeneous strip) as whole processes,
    alternating with the cheapest hand-picked configuration at the achieved error (as a whole
    process too, on the same scene, its discretisation given, no estimate)."""
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    targets = [1e-2] if quick else [1e-2, 1e-3, 1e-4, 1e-5]
    rows = []
    for T in targets:
        with tempfile.TemporaryDirectory() as tmp:
            run_dir = os.path.join(tmp, "acc")
            acc_walls = [_cli(["--accuracy", f"{T:g}", "-o", run_dir] + QUIET_OUT, tmp, env)]
            info = json.load(open(os.path.join(run_dir, "run.json")))
            resolved = os.path.join(tmp, "chosen.yaml")
            os.replace(os.path.join(run_dir, "config.resolved.yaml"), resolved)
            chosen = timed(lambda: run_scene(resolved, []))          # the chosen discretisation alone, in process
            err = edge_error(chosen, ref)
            hand = cheapest_at(hand_rows, err)
            hand_walls = []
            for k in range(repeats):
                if k:
                    acc_walls.append(_cli(["--accuracy", f"{T:g}", "-o", run_dir + str(k)] + QUIET_OUT, tmp, env))
                if hand:
                    sets = [x for s in hand["sets"] for x in ("--set", s)]
                    hand_walls.append(_cli(["-o", os.path.join(tmp, f"hand{k}"), "--set", "accuracy.estimate=false"]
                                           + sets + QUIET_OUT, tmp, env))
            est = info.get("error_estimate") or {}
            from cellmig.config import load_config
            doc, _ = load_config(resolved)                         # internal units
            cfg = {"degree": doc["discretisation"]["degree"], "cells": doc["domain"]["cells"],
                   "method": doc["time"]["method"], "dt": doc["time"]["dt"], "adaptive": doc["time"]["adaptive"]}
            edges_est = max(est.get("quantities", {}).get(q, {}).get("total", float("nan"))
                            for q in ("disp_left", "disp_right")) if est else float("nan")
            row = {"target": T, "chosen": cfg, "achieved_edge_error": err, "estimated_edge_error": edges_est,
                   "estimate_seconds": est.get("seconds"), "run_wall": chosen["wall"],
                   "whole_process": statistics.median(acc_walls), "whole_process_walls": acc_walls,
                   "hand": hand and hand["label"], "hand_error": hand and hand["edge_error"],
                   "hand_run_wall": hand and hand["wall"],
                   "hand_whole_process": statistics.median(hand_walls) if hand_walls else None,
                   "hand_whole_process_walls": hand_walls}
            row["ratio_run"] = row["run_wall"] / hand["wall"] if hand else None
            row["ratio_whole_process"] = (row["whole_process"] / row["hand_whole_process"]) if hand_walls else None
            rows.append(row)
            print(f"  accuracy {T:g}: {cfg} achieved {err:.2e} (est {edges_est:.2e}); run {chosen['wall']:.3f} s, "
                  f"whole {row['whole_process']:.2f} s; hand {row['hand']} {row['hand_run_wall']} s, whole "
                  f"{row['hand_whole_process']}", flush=True)
    return rows


def peer_table(peer_rows, ours, levels=(1e-2, 1e-3, 1e-4, 1e-5)):
    """At each error level: the peer's cheapest run and ours (hand-picked or accuracy-driven)."""
    out = []
    for lv in levels:
        p, o = cheapest_at(peer_rows, lv), cheapest_at(ours, lv)
        out.append({"level": lv, "peer": p and p["label"], "peer_wall": p and p["wall"],
                    "peer_error": p and p["edge_error"], "ours": o and o["label"], "ours_wall": o and o["wall"],
                    "ours_error": o and o["edge_error"],
                    "peer_over_ours": (p["wall"] / o["wall"]) if (p and o) else None})
    return out


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    acc = [res for res in results if res.get("accuracy")]
    ncol = len(results) + len(acc)
    fig, axes = plt.subplots(1, ncol, figsize=(6.2 * ncol, 6.4), squeeze=False)
    for ax, res in zip(axes[0], results):
        kinds = sorted({r["kind"] for r in res["rows"]})
        for k, mk in zip(kinds, "osd^v"):
            rr = sorted((r for r in res["rows"] if r["kind"] == k), key=lambda r: r["wall"])
            ax.loglog([r["wall"] for r in rr], [r["edge_error"] for r in rr], mk + "-", label=k)
        for (name, rows), col in zip((res.get("peers") or {}).items(), ("tab:purple", "tab:brown")):
            ok = [r for r in rows if np.isfinite(r["edge_error"])]
            ax.loglog([r["wall"] for r in ok], [r["edge_error"] for r in ok], ".", color=col, alpha=0.25, ms=4)
            fr = front(ok)
            ax.loglog([r["wall"] for r in fr], [r["edge_error"] for r in fr], "--", color=col, lw=1.5,
                      label=f"{ok[0]['kind']}: cheapest per error" if ok else name)
        if res.get("accuracy"):
            a = res["accuracy"]
            ax.loglog([r["run_wall"] for r in a], [r["achieved_edge_error"] for r in a], "*", color="k", ms=11,
                      label="cellmig --accuracy T: the chosen run")
            ax.loglog([r["whole_process"] for r in a], [r["achieved_edge_error"] for r in a], "*", mfc="none",
                      color="k", ms=11, label="… the same, whole process (choice, estimate, imports)")
            for r in a:
                ax.annotate(f"T={r['target']:g}", (r["whole_process"], r["achieved_edge_error"]), fontsize=7,
                            xytext=(4, 2), textcoords="offset points")
        ax.axhline(res["reference"]["estimated_error"], color="gray", ls=":", label="reference error (est.)")
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("max relative error of edge displacements (hourly, 8 h)")
        ax.set_title(res["scene"])
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    for ax, res in zip(axes[0][len(results):], acc):
        a = res["accuracy"]
        T = np.array([r["target"] for r in a])
        ax.loglog(T, [r["achieved_edge_error"] for r in a], "k*-", ms=10, label="achieved (true) edge error")
        ax.loglog(T, [r["estimated_edge_error"] for r in a], "o--", color="tab:blue", mfc="none",
                  label="cellmig's estimate")
        ax.loglog(T, T, ":", color="gray", label="= target")
        ax2 = ax.twinx()
        ax2.semilogx(T, [r["whole_process"] for r in a], "s-", color="tab:red", label="whole process s")
        ax2.semilogx(T, [r["hand_whole_process"] or np.nan for r in a], "s--", color="tab:red", mfc="none",
                     label="cheapest hand-picked at that error, whole process s")
        ax2.set_ylabel("wall time [s]", color="tab:red")
        ax.set_xlabel("requested accuracy T (cellmig run --accuracy T)")
        ax.set_ylabel("relative edge error")
        ax.set_title(f"{res['scene']}: accuracy on request")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.3, -0.13))
        ax2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.8, -0.13))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def homogeneous_with_peers(quick: bool, log=print):
    """The homogeneous strip's study with the peers and the accuracy-driven runs."""
    wp = study("homogeneous.yaml", quick)
    ref = wp["_ref_run"]
    wp["speedups"] = speedups(wp["rows"])
    log("peers: numpy P1 BE grid")
    p1 = p1be_grid(ref, quick)
    log("peers: FD + solve_ivp methods and grid")
    meth = fd_methods(ref, quick)
    best = min(("LSODA", "BDF", "Radau"), key=lambda m: sum(r["wall"] for r in meth if r["method"] == m))
    fd = fd_grid(ref, quick, method=best)
    wp["peers"] = {"p1be": p1, "fd": fd}
    wp["fd_methods"] = meth
    wp["fd_method"] = best
    log("accuracy-driven runs")
    wp["accuracy"] = accuracy_driven(ref, wp["rows"], quick, repeats=1 if quick else 3)
    ours = wp["rows"] + [{"label": f"--accuracy {r['target']:g} (chosen run)", "wall": r["run_wall"],
                          "edge_error": r["achieved_edge_error"]} for r in wp["accuracy"]]
    wp["peer_tables"] = {"p1be": peer_table(p1, ours), "fd": peer_table(fd, ours)}
    return wp


def _g(x, fmt="{:.3g}"):
    return "—" if x is None else fmt.format(x)


def markdown_scene(wp) -> list[str]:
    """One scene's section of docs/accuracy-vs-speed.md: its configurations, the speed-ups
    over the paper's scheme, and (homogeneous strip) the accuracy-driven runs and the peers."""
    ref = wp["reference"]
    L = [f"### {wp['scene']}", "",
         f"Reference: P2, {ref['cells']} cells, BDF2, dt = {ref['dt']} s; estimated error {ref['estimated_error']:.1e}.", "",
         "| configuration | unknowns | steps | wall s | edge error | σ_xx profile error |", "|---|---|---|---|---|---|"]
    for r in wp["rows"]:
        L.append(f"| {r['label']} ({r['kind']}) | {r['dofs']} | {r['steps']} | {r['wall']:.3f} | "
                 f"{r['edge_error']:.2e} | {r['profile_error']:.2e} |")
    L += ["", "| target error | cheapest of all | wall s | cheapest paper scheme | wall s | speed-up |",
          "|---|---|---|---|---|---|"]
    for tgt, s in wp["speedups"].items():
        mark = " (≥, extrapolated)" if s.get("extrapolated") else ""
        L.append(f"| {tgt} | {s['best'] or 'not reached'} | {_g(s['best_wall'])} | "
                 f"{s['paper'] or 'not reached'} | {_g(s['paper_wall'])} | {_g(s['speedup'], '{:.1f}×')}{mark} |")
    L.append("")
    return L + markdown_peers(wp)


def markdown_peers(wp) -> list[str]:
    """Markdown of the peers at their best and of the accuracy-driven runs (homogeneous strip)."""
    L = []

    def _at(T):
        h = cheapest_at(wp["rows"], T)
        return f"{h['label']}: {h['wall']:.3f}" if h else "none"

    if wp.get("accuracy"):
        L += ["#### Accuracy on request: `cellmig run --accuracy T`", "",
              "The default scene (the homogeneous strip) with a requested accuracy T, as a whole process "
              "(imports, the choice of the discretisation, the run, its error estimate; fields and figures off), "
              "median of repeats; the chosen discretisation is run again in process for its true edge error "
              "and the wall of the run alone. Beside it the cheapest hand-picked configuration above at "
              "≤ that error, its run alone and as a whole process (`cellmig run --set ...`, estimate off):", "",
              "| T | chosen | achieved error | estimated | run s | whole process s | cheapest hand-picked | "
              "its run s | its whole process s | run ratio | whole-process ratio | cheapest hand-picked at ≤ T, run s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in wp["accuracy"]:
            c = r["chosen"]
            ch = f"P{c['degree']} n={c['cells']} {c['method']} " + ("adaptive" if c["adaptive"] else f"dt={c['dt']:g}s")
            L.append(f"| {r['target']:g} | {ch} | {r['achieved_edge_error']:.2e} | {r['estimated_edge_error']:.2e} | "
                     f"{r['run_wall']:.3f} | {r['whole_process']:.2f} | {r['hand'] or 'none reaches it'} | "
                     f"{_g(r['hand_run_wall'])} | {_g(r['hand_whole_process'])} | {_g(r['ratio_run'], '{:.2f}×')} | "
                     f"{_g(r['ratio_whole_process'], '{:.2f}×')} | {_at(r['target'])} |")
        L += ["", "(ratios: the accuracy-driven run over the cheapest hand-picked one at its achieved error; the "
              "last column is the cheapest hand-picked configuration that meets the target itself.)", ""]
    if wp.get("peers"):
        p1, fd = wp["peers"]["p1be"], wp["peers"]["fd"]
        L += ["#### Peers at their best, in the same run", "",
              f"(a) numpy P1 + backward Euler (benchmarks/peers.py `p1be_strip`: vectorised, own Newton with the "
              f"analytic Jacobian, banded LU), {len(p1)} runs over (cells, dt); "
              f"(b) finite differences + `solve_ivp` (`fd_strip`: analytic banded Jacobian, atol per variable), "
              f"{len(fd)} runs over (cells, rtol, atol) with {wp['fd_method']}, the fastest of:", "",
              "| method | cells | rtol | wall s | nfev | njev | edge error |", "|---|---|---|---|---|---|---|"]
        for r in wp["fd_methods"]:
            L.append(f"| {r['method']} | {r['cells']} | {r['rtol']:g} | {r['wall']:.3f} | {r['nfev']} | {r['njev']} | "
                     f"{r['edge_error']:.2e} |")
        L += ["", "At each error level the peer's cheapest run against cellmig's cheapest (hand-picked or the "
              "run an accuracy request chose), time integration in process for both. cellmig's side here is "
              "this script's hand-picked set (fixed-step BDF2, P1) and the accuracy-driven runs, which bound "
              "every reported quantity at T with Newton at 1e-4 T, each side timed as the median of 3 consecutive repeats; "
              "issue 12's FD bar is benchmarks/fd_front.py's comparison, both sides' cheapest of their grids "
              "in paired rounds (its section above):", "",
              "| error ≤ | peer | cheapest peer run | its error | wall s | cellmig's cheapest | its error | wall s | "
              "peer / cellmig |", "|---|---|---|---|---|---|---|---|---|"]
        for name, title in (("p1be", "numpy P1 BE"), ("fd", f"FD + {wp['fd_method']}")):
            for r in wp["peer_tables"][name]:
                L.append(f"| {r['level']:g} | {title} | {r['peer'] or 'not reached'} | {_g(r['peer_error'], '{:.2e}')} | "
                         f"{_g(r['peer_wall'])} | {r['ours'] or 'not reached'} | {_g(r['ours_error'], '{:.2e}')} | "
                         f"{_g(r['ours_wall'])} | {_g(r['peer_over_ours'], '{:.2f}×')} |")
        L.append("")
    return L




def main(argv=None):
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    log = lambda m: print(f"[workprecision {time.perf_counter() - t0:6.1f} s] {m}", flush=True)
    log("homogeneous strip: cellmig configurations and reference")
    wp = homogeneous_with_peers(a.quick, log)
    res = {"quick": a.quick, "wall_total_s": time.perf_counter() - t0, "workprecision": [wp]}
    stem = "workprecision_quick" if a.quick else "workprecision"
    # the other scenes' panels from the last full runner's results (benchmarks/run.py), when there
    saved = os.path.join(HERE, "results", "accuracy.json")
    others = []
    if not a.quick and os.path.exists(saved):
        full = json.load(open(saved))
        others = [dict(w, scene=f"{w['scene']} (benchmarks/run.py, {full.get('date', '?')})")
                  for w in full.get("workprecision", []) if w["scene"] != "homogeneous.yaml"]
    plot([wp] + others, os.path.join(a.out, stem + ".png"))
    write_result(os.path.join(a.out, stem + ".json"), res)
    md = "\n".join(markdown_scene(wp)) + "\n"
    with open(os.path.join(a.out, stem + ".md"), "w") as fh:
        fh.write(md)
    for name, tab in wp["peer_tables"].items():
        for r in tab:
            log(f"{name} at ≤{r['level']:g}: peer {r['peer']} {r['peer_wall']} s; ours {r['ours']} {r['ours_wall']} s; "
                f"peer/ours {r['peer_over_ours']}")
    log(f"done: {os.path.join(a.out, stem + '.json')}")
    return res


if __name__ == "__main__":
    main()
