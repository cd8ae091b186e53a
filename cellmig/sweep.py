"""`cellmig sweep`: one run per point of a parameter grid, concurrently where it can.

Every point is validated before any runs. A point whose folder holds a run completed with
the same fingerprint (resolved config, cellmig and plugin versions: provenance.py) is
skipped; the others run through `cellmig.ensemble.map_points` — here one after another (on
every MPI rank together under `mpiexec -n 2 cellmig sweep`), on `-j N` local worker
processes, or on the workers of `mpiexec -n K python -m mpi4py.futures -m cellmig sweep`.
Each point writes its own run folder from its worker; only this process writes
summary.csv (after every point that ends) and profiles.png, and prints.
"""
from __future__ import annotations

import csv
import itertools
import json
import os
import re
import sys

from cellmig.cli import EXIT_CONFIG, _execute, config_error, say

SUMMARY_COLUMNS = ["status", "t", "t_end", "x_min", "x_max", "x_centroid", "y_min", "y_max", "y_centroid",
                   "sigma_xx_max", "wall_seconds", "warnings", "reason"]


def _slug(s):
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", s)


def sweep_axes(params):
    """[(key, [values])] from --param KEY=V1,V2,...; an axis without values is an error."""
    axes = []
    for item in params:
        key, eq, vals = item.partition("=")
        values = [v.strip() for v in vals.split(",") if v.strip()]
        if not eq or not key.strip():
            raise ValueError(f"--param {item!r}: expected KEY=V1,V2,...")
        if not values:
            raise ValueError(f"--param {item!r}: no values given for {key.strip()} (expected KEY=V1,V2,...)")
        if key.strip() in [k for k, _ in axes]:
            raise ValueError(f"--param {key.strip()}: given twice (put all its values in one --param)")
        axes.append((key.strip(), values))
    return axes


def point_status(d, cfg) -> tuple[bool, str]:
    """(up to date, what to say) for a sweep point's folder: it is up to date only when it
    completed with this very resolved config, cellmig version and plugin versions."""
    import yaml

    from cellmig.config import resolved_yaml, with_units
    from cellmig.provenance import config_changes, fingerprint, fingerprint_changes
    try:
        info = json.load(open(os.path.join(d, "run.json")))
    except FileNotFoundError:
        return False, "to run (no earlier run in its folder)"
    except (OSError, ValueError):
        return False, "rerun: its run.json is unreadable"
    if info.get("status") != "completed":
        return False, f"rerun: the earlier run is {info.get('status')}"
    old = info.get("fingerprint")
    if not old:
        return False, "rerun: no record of the config and versions it ran with"
    text = resolved_yaml(cfg)
    new = fingerprint(cfg, text)
    why = fingerprint_changes(old, new)
    if old.get("config_sha256") != new["config_sha256"]:
        try:
            before = yaml.safe_load(open(os.path.join(d, "config.resolved.yaml")))
            diff = config_changes(before, yaml.safe_load(yaml.safe_dump(with_units(cfg))))
        except (OSError, yaml.YAMLError):
            diff = []
        why.insert(0, f"the config changed ({'; '.join(diff) if diff else 'config.resolved.yaml is missing'})")
    if why:
        return False, "rerun: " + ", ".join(why)
    return True, "completed earlier with the same config and versions, skipped"


def run_point(task) -> int:
    """One point, in whatever process the ensemble gives it: (cfg, folder, argv) -> exit
    status. In a worker the config's plugin modules are imported first (their types must be
    registered there too) and the run spans this process alone (ensemble.own_comm)."""
    cfg, folder, argv = task
    from cellmig import ensemble
    ensemble.prepare_point(cfg)
    return _execute(cfg, folder, True, argv=argv)


def _jobs(a) -> int:
    from cellmig.ensemble import usable_cores
    j = getattr(a, "jobs", 1) or 1
    return usable_cores() if j == 0 else j


def cmd_sweep(a):
    from cellmig import ensemble
    from cellmig.config import ConfigError, load_config
    try:
        axes = sweep_axes(a.param)
    except ValueError as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    if (getattr(a, "jobs", None) or 0) < 0:
        say(f"error: -j {a.jobs}: expected a number of worker processes (0: one per core)", err=True)
        return EXIT_CONFIG
    jobs = _jobs(a)
    comm = ensemble.own_comm()
    kind = ensemble.executor_kind(jobs)
    if kind == "processes" and comm.Get_size() > 1:
        say(f"error: -j {jobs} under mpiexec with {comm.Get_size()} ranks: either every point on all ranks "
            "(no -j), or the points spread over the ranks with `mpiexec -n K python -m mpi4py.futures -m cellmig "
            "sweep ...`", err=True)
        return EXIT_CONFIG
    points = list(itertools.product(*[[(k, v) for v in vs] for k, vs in axes]))
    # validate every point before running any
    cfgs = []
    for pt in points:
        sets = list(a.set) + [f"{k}={v}" for k, v in pt]
        try:
            cfg, _ = load_config(a.config, sets)
        except ConfigError as exc:
            return config_error(exc)
        cfgs.append(cfg)
    base = os.path.abspath(a.output or os.path.join("runs", os.path.splitext(os.path.basename(a.config))[0] + "-sweep"))
    root = comm.Get_rank() == 0
    if root:
        os.makedirs(base, exist_ok=True)
    comm.Barrier()
    keys = [k for k, _ in axes]
    names = ["_".join(_slug(f"{k.split('.')[-1]}={v}") for k, v in pt) for pt in points]
    folders = [os.path.join(base, n) for n in names]
    rows: list = [None] * len(points)

    def record(i, error=None):
        """Point i's row of summary.csv from its run.json (rank 0), written at once."""
        if not root:
            return
        try:
            info = json.load(open(os.path.join(folders[i], "run.json")))
        except (OSError, ValueError):
            info = {"status": "failed", "reason": error or "no run.json"}
        if error and info.get("status") in (None, "running"):
            info = {**info, "status": "failed", "reason": error}
        s = info.get("summary") or {}
        vals = {"status": info.get("status"), "t": info.get("t"), "t_end": cfgs[i]["time"]["end"],
                "wall_seconds": info.get("wall_seconds"), "reason": info.get("reason") or "",
                "warnings": " | ".join(info.get("warnings") or [])}
        rows[i] = [names[i]] + [v for _, v in points[i]] + [vals[c] if c in vals else s.get(c) for c in SUMMARY_COLUMNS]
        write_summary(base, keys, rows, points, names)
        return info

    tasks, todo = [], []
    for i, cfg in enumerate(cfgs):
        done, why = point_status(folders[i], cfg) if root else (None, None)
        done, why = comm.bcast((done, why), root=0)
        say(f"[sweep] {names[i]}: {why}")
        if done:
            record(i)
        else:
            todo.append(i)
            tasks.append((cfg, folders[i], list(sys.argv)))
    if tasks and kind != "serial":
        where = (f"the {ensemble.futures_workers()} workers of mpi4py.futures" if kind == "mpi4py.futures"
                 else f"{min(jobs, len(tasks))} local worker processes")
        say(f"[sweep] {len(tasks)} point(s) on {where}")
    failed = [False]

    def on_done(o):
        i = todo[o.index]
        failed[0] |= (not o.ok) or o.value != 0
        info = record(i, None if o.ok else o.error)
        if root:
            if info.get("status") == "completed":
                say(f"[sweep] {names[i]}: completed in {o.seconds:.1f} s")
            else:
                say(f"[sweep] {names[i]}: {info.get('status')}: {info.get('reason') or o.error}")

    ensemble.map_points(run_point, tasks, jobs=jobs, petsc_options=_petsc_tokens(), on_done=on_done)
    if root:
        from cellmig.plotting import plot_sweep, sweep_points
        done_points = sweep_points(base)
        if plot_sweep(base, done_points):
            say(f"[sweep] profiles.png: {', '.join(label for label, _ in done_points)}")
        say(f"[sweep] summary: {os.path.join(base, 'summary.csv')}")
    return 1 if failed[0] else 0


def _petsc_tokens() -> list[str]:
    """The command line's PETSc options (for the workers' PETSc)."""
    from cellmig.core import options
    return options.command_line_tokens()


def write_summary(base, keys, rows, points=None, names=None):
    """summary.csv: a row per point in grid order; points still to run: status `pending`."""
    out = []
    for i, r in enumerate(rows):
        if r is None:
            if names is None:
                continue
            r = [names[i]] + [v for _, v in points[i]] + ["pending" if c == "status" else "" for c in SUMMARY_COLUMNS]
        out.append(r)
    tmp = os.path.join(base, "summary.csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["point"] + keys + SUMMARY_COLUMNS)
        w.writerows(out)
    os.replace(tmp, os.path.join(base, "summary.csv"))
