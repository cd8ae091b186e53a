"""The default `cellmig run` against the independent numpy P1 + backward-Euler peer, side by
side, at the same 8 h edge error (issue 12: cellmig ≤ 0.5× the peer, at an error ≤ 1e-3).

    python benchmarks/default_run.py            # ≥ 5 alternating repeats, 8 h (a few minutes)
    python benchmarks/default_run.py --quick    # the machinery in seconds (1 h scene, 1 repeat)

1. The default run as a user starts it: `python -m cellmig run -o DIR` (no config, figures
   and every file included), a whole process, from the tree this script lives in.
2. Its 8 h edge error: the discretisation it chose (its config.resolved.yaml) is run again
   in process with hourly samples and compared with a converged reference (P2, BDF2,
   800 cells, dt 5 s; the error definition of benchmarks/workprecision.py).
3. The peer (benchmarks/peers.py, written from MODEL.md, no cellmig) over a grid of (cells,
   dt) in process; its cheapest run whose error is ≤ the default run's is the one timed.
4. Both as whole processes (the peer: `python benchmarks/peers.py p1be --cells N --dt S
   --out DIR`, writing its edge trajectory and final profile), alternating, under the CPU
   lock one run at a time when CELLMIG_CPU_LOCK is set; medians; the ratio.
Writes benchmarks/results/default_run.json (--out) and prints a table.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)

import peers  # noqa: E402
from common import edge_error, machine_line, once, run_scene, write_result  # noqa: E402

BAR = 0.5            # the bar: cellmig's whole process ≤ 0.5× the peer's
ERROR_BAR = 1e-3
ACCURACY_TARGET, ACCURACY_SECONDS = 1e-5, 2.0    # and `cellmig run --accuracy 1e-5` ≤ 2 s, whole process


def peer_params_match(cfg) -> list[str]:
    """The peer solves the homogeneous strip with peers.py's constants: say where the default
    scene differs (then the comparison would be of two different scenes)."""
    m, d = cfg["model"], cfg["domain"]
    want = {("domain", "type"): (d["type"], "interval"), ("domain", "length"): (d["length"], 500.0),
            ("reduction",): (m["reduction"]["type"], "strip"), ("material",): (m["material"]["type"], "neo_hookean"),
            ("mu",): (m["material"]["mu"], peers.MU), ("height",): (m["height"], peers.H0),
            ("zeta",): (m["traction"]["zeta"], peers.ZETA), ("f_ref",): (m["traction"]["f_ref"], peers.FREF),
            ("xi",): (m["traction"]["xi"], 0.0), ("kappa",): (m["flow_rule"]["kappa"], peers.KAPPA),
            ("gamma",): (m["flow_rule"]["gamma"], 0.0), ("substrate",): (m["substrate"]["type"], "uniform")}
    bad = []
    for k, (have, should) in want.items():
        if (have != should) if isinstance(should, str) else abs(float(have) - should) > 1e-12 * max(1.0, abs(should)):
            bad.append(f"{'.'.join(k)}: default scene {have!r}, peer {should!r}")
    return bad


def whole(cmd, cwd, env):
    """One whole process, timed (common.once: the clock starts once the lock is held)."""
    wall, p = once(lambda: subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True))
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stdout[-2000:]}{p.stderr[-2000:]}")
    return wall, p.stdout


HEADING = "## The default run against an independent numpy solver"


def markdown(res) -> list[str]:
    c, p = res["cellmig"], res["peer"]
    ch = c["chosen"]
    L = [HEADING, "",
         f"`python benchmarks/default_run.py` ({machine_line(res)}): the default `cellmig run` (no config: the homogeneous "
         "strip, 8 h; a whole process with every file and both figures) against the independent numpy P1 + "
         "backward-Euler peer (`python benchmarks/peers.py p1be`, a whole process writing its edge trajectory and "
         "final profile, no figure) at its cheapest (cells, dt) of a grid reaching the default run's 8 h edge "
         f"error; {res['repeats']} alternating repeats, medians.", "",
         "| | discretisation | 8 h edge error | median s | runs s |", "|---|---|---|---|---|",
         f"| `cellmig run` | P{ch['degree']}, {ch['cells']} cells, {ch['method']}, "
         + ("adaptive" if ch["adaptive"] else f"dt {ch['dt']:g} s")
         + f" | {c['edge_error']:.2e} | {c['median']:.3f} | " + ", ".join(f"{x:.2f}" for x in c["walls"]) + " |",
         f"| numpy P1 BE peer | P1, {p['cells']} cells, beuler, dt {p['dt']:g} s | {p['edge_error']:.2e} | "
         f"{p['median']:.3f} | " + ", ".join(f"{x:.2f}" for x in p["walls"]) + " |",
         f"| the peer with a figure (`--figures`: edges over time, final σ_xx) | the same | {p['edge_error']:.2e} | "
         f"{p['with_figure']['median']:.3f} | " + ", ".join(f"{x:.2f}" for x in p["with_figure"]["walls"]) + " |", "",
         f"cellmig / peer = **{res['ratio_cellmig_over_peer']:.2f}** (the issue's bar: ≤ {res['bar']} at an error ≤ "
         f"{ERROR_BAR:g}: {'met' if res['meets_bar'] else 'not met'}"
         + ("" if p.get("reaches_cellmig_error", True) else "; no peer run of the grid reached the default run's "
            "error, the peer row is its most accurate one") + "); against the peer with a figure "
         f"{c['median'] / p['with_figure']['median']:.2f}. The peer's time integration alone: "
         f"{p['in_process']:.3f} s; the default run's, run again in process: {c['in_process_run']:.3f} s.", ""]
    acc = res.get("accuracy_run")
    if acc:
        L += [f"`cellmig run --accuracy {acc['target']:g}` ({acc['command']}), the same repeats, whole process "
              f"with every file: median **{acc['median']:.2f} s** (runs " + ", ".join(f"{x:.2f}" for x in acc["walls"])
              + f"; the issue's bar: ≤ {acc['bar_seconds']:g} s: {'met' if acc['meets_bar'] else 'not met'}).", ""]
    return L


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 h scene, small grid, 1 repeat: the machinery only")
    ap.add_argument("--repeats", type=int, default=None, help="alternating whole-process repeats (default 5)")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    repeats = a.repeats or (1 if a.quick else 5)
    out = a.out or os.path.join(HERE, "results", "default_run_quick.json" if a.quick else "default_run.json")
    end_h = 1.0 if a.quick else 8.0
    scene_sets = [f"time.end={end_h:g} h"] if a.quick else []
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    from cellmig.config import load_config
    cfg, _ = load_config(None, scene_sets)
    mismatch = peer_params_match(cfg)
    if mismatch:
        raise SystemExit("the default scene is not the peer's scene: " + "; ".join(mismatch))
    t_end = float(cfg["time"]["end"])
    log = lambda m: print(f"[default_run] {m}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        cell_cmd = lambda k: [sys.executable, "-m", "cellmig", "run", "-o", os.path.join(tmp, f"cellmig{k}")] + \
            [x for s in scene_sets for x in ("--set", s)]
        peer_cmd = lambda k, n, dt: [sys.executable, os.path.join(HERE, "peers.py"), "p1be", "--cells", str(n),
                                     "--dt", f"{dt:g}", "--end", f"{end_h:g}", "--out", os.path.join(tmp, f"peer{k}")]
        log("the default run, once, to see what it chose")
        first_wall, first_out = whole(cell_cmd("first"), tmp, env)
        run_dir = os.path.join(tmp, "cellmigfirst")
        info = json.load(open(os.path.join(run_dir, "run.json")))
        resolved = os.path.join(tmp, "default.resolved.yaml")
        shutil.copy(os.path.join(run_dir, "config.resolved.yaml"), resolved)
        rcfg, _ = load_config(resolved)
        chosen = {"degree": rcfg["discretisation"]["degree"], "cells": rcfg["domain"]["cells"],
                  "method": rcfg["time"]["method"], "dt": rcfg["time"]["dt"], "adaptive": rcfg["time"]["adaptive"]}
        log(f"reference (P2, BDF2{', quick' if a.quick else ''})")
        nref, dtref = (200, 15) if a.quick else (800, 5)
        ref = once(lambda: run_scene(resolved, ["discretisation.degree=2", "time.method=bdf", "time.adaptive=false",
                                                f"domain.cells={nref}", f"time.dt={dtref} s"]))[1]
        again = once(lambda: run_scene(resolved, []))[1]
        err_cellmig = edge_error(again, ref)
        log(f"the default run chose {chosen}: edge error {err_cellmig:.2e} (in-process run {again['wall']:.3f} s)")
        log("the peer over a grid of (cells, dt)")
        # (250 cells and 12 s: the peer's space and time errors have opposite signs, so its
        # error is not monotone in either; these let it reach the default run's 1.45e-4)
        cells = [25, 50, 100] if a.quick else [50, 75, 100, 150, 200, 250, 300, 400]
        dts = [600, 300, 120, 60, 30] if a.quick else [600, 300, 240, 120, 60, 30, 20, 15, 12, 10, 7.5, 5]
        grid = []
        for n in cells:
            for dt in dts:
                if t_end / dt * (4e-4 + 2e-6 * n) * 1.6 > 6.0:
                    continue
                r = once(lambda: peers.p1be_strip(n, dt, t_end=t_end))[1]
                grid.append({"cells": n, "dt": dt, "wall": r["wall"], "edge_error": edge_error(r, ref)})
        ok = [g for g in grid if g["edge_error"] <= err_cellmig]
        reaches = bool(ok)
        if reaches:
            pick = min(ok, key=lambda g: g["wall"])
        else:   # said in the result, not hidden: the peer is then timed at its most accurate grid run
            pick = min(grid, key=lambda g: g["edge_error"])
            log(f"no peer run of the grid reaches {err_cellmig:.2e}: timing its most accurate one instead")
        log(f"the peer at ≤ {err_cellmig:.2e}: {pick['cells']} cells, dt {pick['dt']:g} s, error "
            f"{pick['edge_error']:.2e}, {pick['wall']:.3f} s in process")
        target = 1e-3 if a.quick else ACCURACY_TARGET
        acc_cmd = lambda k: cell_cmd(f"acc{k}") + ["--accuracy", f"{target:g}"]
        tc, tp, tpf, ta = [first_wall], [], [], []          # the first run is the first repeat
        for k in range(repeats):
            if k:
                tc.append(whole(cell_cmd(k), tmp, env)[0])
            ta.append(whole(acc_cmd(k), tmp, env)[0])
            tp.append(whole(peer_cmd(k, pick["cells"], pick["dt"]), tmp, env)[0])
            tpf.append(whole(peer_cmd(f"f{k}", pick["cells"], pick["dt"]) + ["--figures"], tmp, env)[0])
            log(f"repeat {k + 1}/{repeats}: cellmig {tc[-1]:.3f} s, peer {tp[-1]:.3f} s, peer with a figure "
                f"{tpf[-1]:.3f} s")
        files = sorted(os.listdir(run_dir))
    mc, mp = statistics.median(tc), statistics.median(tp)
    ma = statistics.median(ta)
    res = {"quick": a.quick, "end_h": end_h, "repeats": repeats,
           "accuracy_run": {"target": target, "walls": ta, "median": ma, "bar_seconds": ACCURACY_SECONDS,
                            "command": "python -m cellmig run -o DIR --accuracy " + f"{target:g}"
                            + (f" --set time.end={end_h:g}h" if a.quick else ""),
                            "meets_bar": bool(ma <= ACCURACY_SECONDS)},
           "cellmig": {"command": "python -m cellmig run -o DIR" + (f" --set time.end={end_h:g}h" if a.quick else ""),
                       "chosen": chosen, "edge_error": err_cellmig,
                       "estimated_error": (info.get("error_estimate") or {}).get("largest"),
                       "walls": tc, "median": mc, "timing": info.get("timing"), "files": files,
                       "in_process_run": again["wall"]},
           "peer": {"command": f"python benchmarks/peers.py p1be --cells {pick['cells']} --dt {pick['dt']:g}",
                    "cells": pick["cells"], "dt": pick["dt"], "edge_error": pick["edge_error"], "walls": tp,
                    "median": mp, "in_process": pick["wall"], "grid": grid, "reaches_cellmig_error": reaches,
                    "with_figure": {"walls": tpf, "median": statistics.median(tpf)}},
           "reference": {"cells": nref, "dt": dtref, "degree": 2, "method": "bdf2"},
           "ratio_cellmig_over_peer": mc / mp, "bar": BAR,
           "meets_bar": bool(mc / mp <= BAR and err_cellmig <= ERROR_BAR and reaches)}
    print(f"\n{'':10s} {'discretisation':34s} {'8 h edge error' if not a.quick else 'edge error':>14s} "
          f"{'median s':>9s}  runs")
    print(f"{'cellmig':10s} {str(chosen['degree']) + ' ' + str(chosen['cells']) + ' cells ' + chosen['method'] + ' dt ' + format(chosen['dt'], 'g'):34s} "
          f"{err_cellmig:14.2e} {mc:9.3f}  " + " ".join(f"{x:.2f}" for x in tc))
    print(f"{'peer':10s} {'P1 ' + str(pick['cells']) + ' cells beuler dt ' + format(pick['dt'], 'g'):34s} "
          f"{pick['edge_error']:14.2e} {mp:9.3f}  " + " ".join(f"{x:.2f}" for x in tp))
    print(f"cellmig / peer = {mc / mp:.2f} (bar ≤ {BAR}, error ≤ {ERROR_BAR:g}): "
          f"{'met' if res['meets_bar'] else 'NOT met'}")
    print(f"cellmig run --accuracy {target:g}: median {ma:.2f} s (bar ≤ {ACCURACY_SECONDS:g} s)")
    return write_result(out, res)


if __name__ == "__main__":
    main()
