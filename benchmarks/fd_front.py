"""cellmig against the FD + solve_ivp peer at its best, error level by error level, in one run.

    python benchmarks/fd_front.py [--quick] [--out benchmarks/results/fd_front.json]
    python benchmarks/fd_front.py --search      # both grids (~1.5 min), then the timed runs (~1.5 min)

The peer's best configurations come from the full grid of `benchmarks/workprecision.py`
(cells × rtol × atol per variable, the analytic banded Jacobian, LSODA; its Pareto front is
kept in benchmarks/results/workprecision.json; re-searching it takes ~25 minutes) and from
a grid refined as far as cellmig's (`--search`: cells at 2^(1/4) steps, rtol at half
decades), the front over both; re-timing a front takes seconds. Each front point of the peer and each cellmig
configuration is timed here, side by side, under the machine's CPU lock
(CELLMIG_CPU_LOCK), median of 5 repeats (3 above 1 s), as the time integration alone
(in process, no outputs) — the same measure as workprecision.py's tables. cellmig's
configurations: the scheme the accuracy's choice (`app/accuracy_runs.choose`) picks (P2, BDF3, graded start γ = 2 over
the first report interval(s)) with Newton stopped on its update (`solver.update_tolerance`,
core/newton.py) at 1 % of the a-priori model's error (a hand-picked setting: the choice sets
1e-4 of its target) over a diagonal of (cells, dt), and the best fixed-step
BDF2 runs of workprecision.py, and the front of cellmig's own grid: as the peer's
(cells, rtol, atol) come from a grid, so do cellmig's (cells, dt, the grading exponent γ
and the graded span, `time.grading`/`time.grading_span`: a user's config keys; `--search`
runs each once and keeps the grid and its front in results/fd_front_grid.json, which the
timed run re-times). Error: the largest relative error of the two edge
displacements sampled hourly over 8 h against a P2/BDF2 reference (800 cells, dt 5 s;
`--quick`: 200 cells, dt 30 s, and fewer points).

At each level 1e-2 … 1e-5: the peer's cheapest run and cellmig's cheapest at ≤ that
error, and peer / cellmig (the issue's bar: ≥ 1 at every level), the ratio from paired
rounds: each side's 3 cheapest candidates at the level timed interleaved, 7 rounds, the
median of the rounds' ratios (`paired`).

Then the accuracy-driven runs (`accuracy_runs.choose` at T = 1e-2 … 1e-5, its Newton and all,
sampled as an accuracy request samples) against the cheapest run of cellmig's grid at ≤
their error, once in every reported quantity (what a request bounds: accuracy.difference's
measure against the same reference) and once in the edges alone, in paired rounds too (the
issue's bar: ≤ 2×).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

from common import CONFIGS, edge_error, once, run_scene, timed_run, write_result  # noqa: E402
from workprecision import front as pareto  # noqa: E402

LEVELS = (1e-2, 1e-3, 1e-4, 1e-5)
# (cells, dt s) of the chosen scheme along the cost-optimal diagonal (accuracy.C_H, C_T:
# e_h ≈ 0.6 (h/L)², e_t ≈ 0.06 (dt/1 h)³)
GRADED = [(8, 3600), (12, 1800), (16, 1800), (16, 900), (24, 900), (32, 450), (40, 400), (48, 450), (64, 300), (96, 225),
          (128, 150), (192, 150), (256, 100), (384, 75)]
GRADED_QUICK = [(16, 900), (32, 450), (64, 300)]
BDF2 = [(25, 600), (44, 225), (50, 120), (100, 60), (200, 30)]
# cellmig's grid (--search): (cells, dt s) near the diagonal × γ × graded span (None: the
# chosen scheme's, accuracy.grading_span: 16 dt rounded up to whole hours, 8 dt at dt 1800 s; repeats run once). γ < 2 grades fewer steps than the chosen scheme's
# 2, at the cost of order near t = 0: where the error is loose that is the cheaper side
SEARCH_PAIRS = [(8, 3600), (10, 3600), (12, 3600), (8, 1800), (12, 1800), (16, 1800), (12, 2400), (16, 2400),
                (10, 1200), (12, 1200), (16, 1200), (24, 900), (32, 900), (24, 600), (32, 600), (40, 600),
                (24, 400), (40, 400), (48, 450), (64, 300), (96, 225), (128, 150), (128, 225), (192, 150),
                # finer, where σ_xx max and the final profile reach 1e-5 (the edges do at 64 cells)
                (256, 150), (256, 100), (384, 150), (384, 100), (512, 150), (512, 100)]
SEARCH_GRADINGS = (1.25, 1.5, 1.75, 2.0)
SEARCH_SPANS = (None, 7200.0, 14400.0, 28800.0)
SEARCH_QUICK = [(8, 3600, 1.25, 14400.0), (16, 1200, 1.25, 7200.0)]
# the peer's grid refined as much (--search): cells at 2^(1/4) steps (workprecision.py's
# grid has factors of 2), rtol at half decades, both atol scales, each mesh's tolerance
# tightened until its error stops falling (workprecision.fd_grid's rule)
PEER_CELLS = [round(50 * 2 ** (k / 4)) for k in range(0, 25)]          # 50 … 3200
PEER_RTOLS = (1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)
PEER_QUICK = ([71, 141], (1e-3, 3e-4))


RUNS = 5


def timed(fn):
    """fn's run timed by the one rule (common.TIMING_RULE), RUNS runs."""
    return timed_run(fn, RUNS)


# the sides' last comparison: their cheapest candidates at a level timed in interleaved rounds
PAIRED_ROUNDS = 7
CANDIDATES = 3


def paired(sides, rounds=PAIRED_ROUNDS):
    """Each side's candidates ((label, fn) pairs, fn returning a dict with its "wall") timed in
    `rounds` interleaved rounds: every candidate once a round, the order rotated, each under
    the CPU lock. A side's candidate is the one of least median; its walls are the side's
    rounds (not each round's least over the candidates, a minimum of three noisy walls
    against one. The least of three medians, taken from the same rounds, still favours
    the side with more candidates a little: the accuracy-driven ratios, one chosen run
    against three hand-picked ones, lean against the chosen run). The ratio of two sides
    (`ratio`) is the median over the rounds of the ratio of their walls: a slow phase of the
    shared machine falls on both sides of a round alike (consecutive repeats of one side,
    as `timed` makes, put it on one side: the peer's 59-cell run took 7.0 ms in one run of
    this script and 13.6 ms in the next)."""
    flat = [(side, label, fn) for side, cands in sides.items() for label, fn in cands]
    walls = {(side, label): [] for side, label, _ in flat}
    for r in range(rounds):
        k = r % len(flat)
        for side, label, fn in flat[k:] + flat[:k]:
            walls[(side, label)].append(once(fn)[0])
    out = {}
    for side, cands in sides.items():
        best = min(cands, key=lambda c: statistics.median(walls[(side, c[0])]))[0]
        out[side] = {"rounds": list(walls[(side, best)]),
                     "best": best, "best_median": statistics.median(walls[(side, best)]),
                     "candidates": {label: walls[(side, label)] for label, _ in cands}}
    return out


def ratio(a, b):
    """The median over paired rounds of a's wall over b's."""
    return statistics.median(x / y for x, y in zip(a["rounds"], b["rounds"]))


def cheapest(rows, key, bound, n=CANDIDATES):
    """The n cheapest rows (by their wall) at `key` ≤ bound."""
    return sorted((r for r in rows if r.get(key) is not None and r[key] <= bound), key=lambda r: r["wall"])[:n]


# hand-picked: Newton stopped on its update (solver.update_tolerance, core/newton.py) at this
# fraction of the error the a-priori model gives (n, dt); the error is measured all the same.
# Not cellmig's own fraction of a target (1e-4): a hand-picked configuration is what a user
# could set by hand, and 1e-2 of the modelled error is the loosest that kept each run's error
# the same as with SNES's own stop, so the hand-picked side is not handicapped.
HAND_NEWTON_FRACTION = 0.01


def graded_sets(n, dt, grading=2.0, span=None):
    """The chosen scheme at (n, dt) (or with another grading exponent and span), its Newton
    stopped on its update at HAND_NEWTON_FRACTION of the error accuracy's a-priori model gives
    this (n, dt)."""
    from cellmig.accuracy import C_H, C_T, grading_span
    modelled = C_H / n ** 2 + C_T * (dt / 3600.0) ** 3
    span = grading_span(dt, 3600.0) if span is None else span
    return [f"domain.cells={n}", "discretisation.degree=2", "time.method=bdf", "time.order=3", f"time.dt={dt} s",
            f"time.grading={grading:g}", f"time.grading_span={span:g} s",
            f"solver.update_tolerance={HAND_NEWTON_FRACTION * modelled:.3g}"]


def searched_label(n, dt, grading, span):
    return f"P2 BDF3 graded n={n} dt={dt}s gamma={grading:g} span={span / 3600:g} h"


def strip_config(sets=()):
    """The homogeneous strip's config with `sets`, without outputs."""
    from cellmig.config import load_config
    cfg, _ = load_config(os.path.join(CONFIGS, "homogeneous.yaml"),
                         list(sets) + ["output.fields=false", "output.figures=false"])
    return cfg


def sampled(sets):
    """The homogeneous strip run as an accuracy request's runs are (accuracy_runs.sample: every
    reported quantity at the report times, the final midline profile; no outputs)."""
    from mpi4py import MPI
    from cellmig.app import accuracy_runs
    return accuracy_runs.sample(strip_config(sets), MPI.COMM_WORLD)


def edges_of(s):
    """A sampled run's edges as run_scene gives them (the times from 0), for edge_error."""
    return {"times": np.concatenate([[0.0], s["t"]]), "disp_left": np.concatenate([[0.0], s["disp_left"]]),
            "disp_right": np.concatenate([[0.0], s["disp_right"]])}


def error_of(s, ref_all):
    """The largest relative error over every reported quantity (edges, centroid, σ_xx max,
    the final σ_xx and u_x profiles: accuracy.difference's measure), the error a
    requested accuracy bounds."""
    from cellmig import accuracy
    return max(accuracy.difference(s, ref_all, accuracy.scales(ref_all)).values())


def search(ref_all, points, log):
    """cellmig's grid: each point run once (as the peer's grid in workprecision.py), with
    its edge error and its error in every reported quantity. A span of None is the chosen
    scheme's (accuracy.grading_span: 16 dt rounded up to whole hours, 8 dt at dt 1800 s), resolved first, so
    that a point that repeats another under another name runs once."""
    from cellmig.accuracy import grading_span
    rows, seen = [], set()
    ref = edges_of(ref_all)
    for n, dt, g, span in points:
        span = grading_span(dt, 3600.0) if span is None else float(span)
        if span < 2 * dt or (n, dt, g, span) in seen:
            continue
        seen.add((n, dt, g, span))
        r = once(lambda: sampled(graded_sets(n, dt, g, span)))[1]     # a grid point is run once
        rows.append({"label": searched_label(n, dt, g, span), "cells": n, "dt": dt, "grading": g, "span": span,
                     "wall": r["wall"], "steps": r["steps"], "edge_error": edge_error(edges_of(r), ref),
                     "error": error_of(r, ref_all)})
    log(f"searched {len(rows)} points")
    return {"rows": rows, "front": pareto(rows)}


def accuracy_driven(ref_all, rows, levels, log, candidates=CANDIDATES):
    """For each target T: the run the accuracy's choice (`app/accuracy_runs.choose`) picks (its Newton, grading and all),
    timed as accuracy_runs.sample runs it, against the cheapest run of cellmig's grid at ≤ its
    error, once in every reported quantity (what the request bounds) and once in the edges
    alone: the grid's `candidates` cheapest at that error (it timed each once) and the
    chosen run in paired rounds (`paired`), the ratio the median of the rounds'."""
    from mpi4py import MPI
    from cellmig.app import accuracy_runs
    ref = edges_of(ref_all)
    out = []
    for T in levels:
        chosen, est, rounds = accuracy_runs.choose(strip_config(), MPI.COMM_WORLD, T, set())
        r = timed(lambda: accuracy_runs.sample(chosen, MPI.COMM_WORLD))
        tc = chosen["time"]
        row = {"target": T, "chosen": f"P2 n={chosen['domain']['cells']} dt={tc['dt']:.4g}s gamma={tc['grading']:g} "
                                      f"span={tc['grading_span'] / 3600:g} h",
               "update_tolerance": chosen["solver"].get("update_tolerance"), "rounds": len(rounds),
               "wall": r["wall"], "walls": r["walls"], "error": error_of(r, ref_all),
               "edge_error": edge_error(edges_of(r), ref), "estimated": est["largest"]}
        chosen_fn = (row["chosen"], lambda: accuracy_runs.sample(chosen, MPI.COMM_WORLD))
        for measure in ("error", "edge_error"):
            ok = cheapest(rows, measure, row[measure], candidates)
            key = "hand_" + measure
            if not ok:
                row[key] = row["ratio_" + measure] = None
                continue
            cands = [(g["label"], lambda g=g: sampled(graded_sets(g["cells"], g["dt"], g["grading"], g["span"])))
                     for g in ok]
            t = paired({"chosen": [chosen_fn], "hand": cands})
            best = next(g for g in ok if g["label"] == t["hand"]["best"])
            row[key] = {"label": best["label"], "wall": t["hand"]["best_median"], measure: best[measure],
                        "chosen_wall": t["chosen"]["best_median"], "paired": t}
            row["ratio_" + measure] = ratio(t["chosen"], t["hand"])
        log(f"--accuracy {T:g}: {row['chosen']}: {row['wall']:.4f} s, error {row['error']:.2e} "
            f"(edges {row['edge_error']:.2e}); over the cheapest hand-picked at that error: "
            f"{_f(row['ratio_error'])} (every quantity), {_f(row['ratio_edge_error'])} (edges)")
        out.append(row)
    return out


def _f(x, fmt="{:.2f}"):
    return "—" if x is None else fmt.format(x)


def bdf2_sets(n, dt):
    return [f"domain.cells={n}", "discretisation.degree=2", "time.method=bdf", f"time.dt={dt} s"]


def peer_search(ref, method, cells, rtols, log):
    """The peer's refined grid: workprecision.fd_grid's search (each mesh's tolerance
    tightened until its error stops falling) on these cells and rtols, each point run once."""
    from workprecision import fd_grid
    rows = fd_grid(ref, False, method, budget=5.0, cells=cells, rtols=rtols, repeats=1)
    log(f"peer: searched {len(rows)} points")
    return rows


def peer_front(path):
    """The FD peer's Pareto front (cells, rtol, atol scale) from workprecision.json's grid."""
    wp = json.load(open(path))["workprecision"][0]
    return pareto([r for r in wp["peers"]["fd"] if r["edge_error"] is not None and r["edge_error"] < 1]), \
        wp["fd_method"]


def main(argv=None):
    import peers
    from workprecision import FD_ATOL, peer_table
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--grid", default=os.path.join(HERE, "results", "workprecision.json"),
                    help="the workprecision.py results holding the peer's grid")
    ap.add_argument("--search", action="store_true", help="run cellmig's grid first (else: its kept front)")
    ap.add_argument("--ours", default=os.path.join(HERE, "results", "fd_front_grid.json"),
                    help="cellmig's grid and front (written by --search)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    log = lambda m: print(f"[fd_front {time.perf_counter() - t0:6.1f} s] {m}", flush=True)
    nref, dtref = (200, 30) if a.quick else (800, 5)
    ref_all = once(lambda: sampled(bdf2_sets(nref, dtref)))[1]
    ref = edges_of(ref_all)
    log(f"reference P2 n={nref} dt={dtref}s: {ref_all['wall']:.1f} s")
    front, method = peer_front(a.grid)
    if a.quick:
        grid = search(ref_all, [(n, dt, g, sp) for n, dt, g, sp in SEARCH_QUICK], log)
        grid["peer_rows"] = peer_search(ref, method, *PEER_QUICK, log)
    elif a.search:
        grid = search(ref_all, [(n, dt, g, sp) for n, dt in SEARCH_PAIRS for g in SEARCH_GRADINGS for sp in SEARCH_SPANS],
                      log)
        grid["peer_rows"] = peer_search(ref, method, PEER_CELLS, PEER_RTOLS, log)
        grid.update(date=time.strftime("%Y-%m-%d %H:%M"), reference={"cells": nref, "dt": dtref})
        write_result(a.ours, grid)
    else:
        grid = json.load(open(a.ours)) if os.path.exists(a.ours) else {"front": [], "peer_rows": []}
    # the peer's front over both its grids (workprecision.py's and the refined one)
    if grid.get("peer_rows"):
        refined = pareto([r for r in grid["peer_rows"] if r["edge_error"] < 1])
        front = pareto(front + refined)
    if a.quick:
        front = front[:3]
    peer_rows = []
    for p in front:
        cu, cp = FD_ATOL[p["atol"]]
        r = timed(lambda: peers.fd_strip(p["cells"], p["rtol"], p["rtol"] * cu, p["rtol"] * cp, method=method))
        peer_rows.append({"label": p["label"], "cells": p["cells"], "rtol": p["rtol"], "atol": p["atol"],
                          "wall": r["wall"], "walls": r["walls"], "edge_error": edge_error(r, ref),
                          "grid_wall": p["wall"], "grid_edge_error": p["edge_error"]})
        log(f"peer {p['label']}: {r['wall']:.4f} s, error {peer_rows[-1]['edge_error']:.2e}")
    runs = [("P2 BDF3 graded", f"P2 BDF3 graded n={n} dt={dt}s", n, dt, graded_sets(n, dt))
            for n, dt in (GRADED_QUICK if a.quick else GRADED)]
    runs += [("P2 BDF2 fixed", f"P2 BDF2 fixed n={n} dt={dt}s", n, dt, bdf2_sets(n, dt))
             for n, dt in (BDF2[:1] if a.quick else BDF2)]
    runs += [("P2 BDF3 graded, searched", g["label"], g["cells"], g["dt"],
              graded_sets(g["cells"], g["dt"], g["grading"], g["span"])) for g in grid["front"]]
    ours = []
    for kind, label, n, dt, sets in runs:
        r = timed(lambda: run_scene("homogeneous.yaml", sets))
        ours.append({"kind": kind, "label": label, "cells": n, "dt": dt, "sets": sets, "wall": r["wall"],
                     "walls": r["walls"], "steps": r["steps"], "dofs": r["dofs"],
                     "ms_per_step": 1e3 * r["wall"] / max(1, r["steps"]), "edge_error": edge_error(r, ref)})
        log(f"{label}: {r['wall']:.4f} s ({r['steps']} steps, {ours[-1]['ms_per_step']:.2f} ms/step), "
            f"error {ours[-1]['edge_error']:.2e}")
    table = peer_table(peer_rows, ours, LEVELS)
    # each level's cheapest candidates of both sides again, in paired rounds: the bar's ratio
    for t in table:
        p_ok, o_ok = cheapest(peer_rows, "edge_error", t["level"]), cheapest(ours, "edge_error", t["level"])
        if not (p_ok and o_ok):
            t["paired"] = None
            continue
        fd = lambda p: peers.fd_strip(p["cells"], p["rtol"], p["rtol"] * FD_ATOL[p["atol"]][0],
                                      p["rtol"] * FD_ATOL[p["atol"]][1], method=method)
        pr = paired({"peer": [(p["label"], lambda p=p: fd(p)) for p in p_ok],
                     "ours": [(o["label"], lambda o=o: run_scene("homogeneous.yaml", o["sets"])) for o in o_ok]})
        t["paired"] = {"peer": pr["peer"]["best"], "peer_wall": pr["peer"]["best_median"],
                       "ours": pr["ours"]["best"], "ours_wall": pr["ours"]["best_median"],
                       "peer_over_ours": ratio(pr["peer"], pr["ours"]), "rounds": pr}
        log(f"level {t['level']:g}: peer / cellmig {t['paired']['peer_over_ours']:.3f} (paired rounds; "
            f"{t['paired']['peer']} against {t['paired']['ours']})")
    driven = accuracy_driven(ref_all, grid.get("rows", []), LEVELS[:2] if a.quick else LEVELS, log)
    res = {"quick": a.quick, "fd_method": method,
           "reference": {"cells": nref, "dt": dtref, "wall": ref_all["wall"]}, "peer": peer_rows, "ours": ours,
           "ours_grid": {"points": len(grid.get("rows", [])), "date": grid.get("date"), "front": len(grid["front"]),
                         "peer_points": len(grid.get("peer_rows", []))},
           "table": table, "bar": "paired peer_over_ours >= 1 at every level",
           "meets_bar": all(t["paired"] is not None and t["paired"]["peer_over_ours"] >= 1 for t in table),
           "accuracy_driven": driven,
           "accuracy_driven_bar": "ratio_error <= 2 at every target (the chosen run over the cheapest hand-picked "
                                  "run at <= its error in every reported quantity)",
           "accuracy_driven_meets_bar": all(d["ratio_error"] is not None and d["ratio_error"] <= 2 for d in driven)}
    out = a.out or os.path.join(HERE, "results", "fd_front_quick.json" if a.quick else "fd_front.json")
    res = write_result(out, res)
    print("\n".join(markdown(res)))
    return res


def markdown(res) -> list[str]:
    """The section of docs/accuracy-vs-speed.md this script's result makes."""
    from common import machine_line
    table, driven = res["table"], res["accuracy_driven"]
    peer_rows, ours = res["peer"], res["ours"]
    L = ["## FD + solve_ivp at its best, and the accuracy-driven runs", "",
         f"`python benchmarks/fd_front.py` ({machine_line(res)}; cellmig's grid of {res['ours_grid']['points']} "
         f"configurations from `--search`, {res['ours_grid'].get('date')}). At each level each side's "
         f"{CANDIDATES} cheapest runs at ≤ that error, timed in {PAIRED_ROUNDS} interleaved rounds, the median of "
         "the rounds' ratios (issue 12's bar: peer / cellmig ≥ 1 at every level: "
         f"{'met' if res['meets_bar'] else 'not met'}).", ""]
    L += ["| error level | FD + solve_ivp cheapest | s | cellmig cheapest | s | peer / cellmig (paired) |",
          "|---|---|---|---|---|---|"]
    err = {r["label"]: r["edge_error"] for r in peer_rows + ours}
    for t in table:
        pt = t["paired"] or {}
        f = (lambda x, s="{:.4f}": "—" if x is None else s.format(x))
        L.append(f"| {t['level']:g} | {pt.get('peer', '—')} ({f(err.get(pt.get('peer')), '{:.1e}')}) | "
              f"{f(pt.get('peer_wall'))} | {pt.get('ours', '—')} ({f(err.get(pt.get('ours')), '{:.1e}')}) | "
              f"{f(pt.get('ours_wall'))} | {f(pt.get('peer_over_ours'), '{:.3f}')} |")
    L += ["", "The accuracy-driven runs (`accuracy_runs.choose` at each T, run as a request runs them) against the "
          "cheapest run of cellmig's grid at ≤ their error, in every reported quantity and in the edges alone "
          "(issue 12's bar: ≤ 2× in every quantity: " + ("met" if res["accuracy_driven_meets_bar"] else "not met")
          + "):", "",
          "| T | chosen | error (every quantity) | edges | s | cheapest hand-picked at ≤ that error | s | ratio |"
          " cheapest at ≤ its edge error | s | ratio |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in driven:
        he, hg = d["hand_error"] or {}, d["hand_edge_error"] or {}
        L.append(f"| {d['target']:g} | {d['chosen']} | {d['error']:.2e} | {d['edge_error']:.2e} | "
              f"{_f((d['hand_error'] or {}).get('chosen_wall', d['wall']), '{:.4f}')} | "
              f"{he.get('label', '—')} | {_f(he.get('wall'), '{:.4f}')} | {_f(d['ratio_error'])} | "
              f"{hg.get('label', '—')} | {_f(hg.get('wall'), '{:.4f}')} | {_f(d['ratio_edge_error'])} |")
    L.append("")
    return L


if __name__ == "__main__":
    main()
