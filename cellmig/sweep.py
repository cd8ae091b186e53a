"""`cellmig sweep`: one run per point of a parameter grid, concurrently where it can.

Every point is validated before any runs. A point whose folder holds a run completed with
the same fingerprint (resolved config, cellmig and plugin versions: provenance.py) is
skipped; the others run through `cellmig.ensemble.map_points` — here one after another (on
every MPI rank together under `mpiexec -n 2 cellmig sweep`), on `-j N` local worker
processes, or on the workers of `mpiexec -n K python -m mpi4py.futures -m cellmig sweep`.
Each point writes its own run folder from its worker; only this process writes
summary.csv (after every point that ends) and profiles.png, and prints.

Each point has a folder of its own, named after its values (point_names), the same from one
invocation to the next. SIGINT/SIGTERM stop the whole sweep (ensemble.Stop): no point starts
after it, the running ones end `interrupted` with their checkpoints, summary.csv says what
became of every point (`not run` for those never started) and the exit status is 128 + the
signal's number.
"""
from __future__ import annotations

import csv
import hashlib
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


# a value that _slug keeps apart from every other such value: words of these characters
# with single spaces between them (each space becomes `_`, which they do not contain)
_PLAIN = re.compile(r"[A-Za-z0-9.=+-]+( [A-Za-z0-9.=+-]+)*")


def _short_hash(*texts) -> str:
    return hashlib.sha256("\x00".join(texts).encode()).hexdigest()[:6]


def point_names(points) -> list[str]:
    """Each point's folder name, `xi=2_Pa_end=8_h`: a part per swept value. A value that is
    not plain (_PLAIN: `2*3 h`, `2/3 h`, `a_b`) gets `~` and a short hash of the value as
    given, so that two values never share a folder and a point's name depends on its own
    values only (the same folder at the next invocation, whatever the other values). Names
    alike all the same (axes whose keys end alike) get a hash of the whole point."""
    def part(k, v):
        s = _slug(f"{k.split('.')[-1]}={v}")
        return s if _PLAIN.fullmatch(v) else f"{s}~{_short_hash(v)}"
    names = ["_".join(part(k, v) for k, v in pt) for pt in points]
    twice = {n for n in names if names.count(n) > 1}
    return [f"{n}~{_short_hash(*(f'{k}={v}' for k, v in pt))}" if n in twice else n for n, pt in zip(names, points)]


def same_points(points, cfgs) -> str | None:
    """Why two points are one (their resolved configs alike: `2 h` and `120 min`), or None."""
    from cellmig.config import resolved_yaml
    seen = {}
    for pt, cfg in zip(points, cfgs):
        text = resolved_yaml(cfg)
        if text in seen:
            other = seen[text]
            diff = [f"{k}: {v1!r} and {v2!r}" for (k, v1), (_, v2) in zip(other, pt) if v1 != v2]
            return f"--param {'; '.join(diff)} are the same point (their resolved configs are identical): give each once"
        seen[text] = pt
    return None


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
    code = _execute(cfg, folder, True, argv=argv, replace=True)    # the sweep decided to (re)run it: point_status
    if code in _SIGNAL_EXITS:
        ensemble.point_stopped_by(code - 128)
    return code


# a run stopped by SIGINT or SIGTERM returns 128 + its number (runner.execute)
_SIGNAL_EXITS = (128 + 2, 128 + 15)
NOT_RUN = "not run"


def _signame(signum) -> str:
    import signal
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _status_in(folder):
    try:
        return json.load(open(os.path.join(folder, "run.json"))).get("status")
    except (OSError, ValueError, AttributeError):
        return None


def _row(name, point, status, reason):
    return [name] + [v for _, v in point] + [status if c == "status" else reason if c == "reason" else ""
                                             for c in SUMMARY_COLUMNS]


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
    twice = same_points(points, cfgs)
    if twice:
        say(f"error: {twice}", err=True)
        return EXIT_CONFIG
    base = os.path.abspath(a.output or os.path.join("runs", os.path.splitext(os.path.basename(a.config))[0] + "-sweep"))
    root = comm.Get_rank() == 0
    from cellmig import folders as run_folders
    try:    # held for the sweep's life (until `held` goes): a second sweep or run into `base` is refused
        held = run_folders.claim_everywhere(comm, a.output or os.path.relpath(base), "sweep", sys.argv,
                                            force=getattr(a, "force", False))
    except run_folders.FolderRefused as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    except PermissionError as exc:
        say(f"error: {exc}", err=True)
        return 1
    if held.note:
        say(f"[sweep] {held.note}")
    keys = [k for k, _ in axes]
    names = point_names(points)
    folders = [os.path.join(base, n) for n in names]
    rows: list = [None] * len(points)

    def record(i, o=None, status=None):
        """Point i's row of summary.csv (rank 0), written at once: from its run.json, or
        `status` and o.error where this sweep left none (a point not run, or stopped
        before its run began)."""
        if not root:
            return
        if status is None and o is not None and o.interrupted:
            status = "interrupted"
        if status is not None:
            info = {"status": status, "reason": o.error if o is not None else ""}
        else:
            try:
                info = json.load(open(os.path.join(folders[i], "run.json")))
            except (OSError, ValueError):
                info = {"status": "failed", "reason": (o.error if o is not None else None) or "no run.json"}
            if o is not None and not o.ok and info.get("status") in (None, "running"):
                info = {**info, "status": "failed", "reason": o.error}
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
        if kind == "serial" and o.ok and o.value in _SIGNAL_EXITS:
            stop.note(o.value - 128)        # the point here was stopped by a signal: so is the sweep
        if not o.started:
            record(i, o, status=NOT_RUN)
            return
        info = record(i, o)
        if root:
            if info.get("status") == "completed":
                # the same number as summary.csv's wall_seconds (run.json's), and the whole point's
                say(f"[sweep] {names[i]}: completed in {info.get('wall_seconds') or 0:.2f} s (the run's wall_seconds; "
                    f"{o.seconds:.2f} s in all with its set-up and figures)")
            else:
                say(f"[sweep] {names[i]}: {info.get('status')}: {info.get('reason') or o.error}")

    def abort(signum):
        """A second signal: the sweep ends at once; summary.csv says so first."""
        for i in todo:
            if root and rows[i] is None:
                running = _status_in(folders[i]) == "running"
                rows[i] = _row(names[i], points[i], "interrupted" if running else NOT_RUN,
                               f"a second {_signame(signum)} ended the sweep at once")
        if root:
            write_summary(base, keys, rows, points, names)

    with ensemble.Stop(on_abort=abort) as stop:
        ensemble.map_points(run_point, tasks, jobs=jobs, petsc_options=_petsc_tokens(), on_done=on_done, stop=stop)
    if stop.signum is not None:
        if root:
            write_summary(base, keys, rows, points, names)
            states = [r[len(keys) + 1] for r in rows if r is not None]
            counts = ", ".join(f"{states.count(s)} {s}" for s in ("completed", "interrupted", "failed", NOT_RUN)
                               if states.count(s))
            say(f"[sweep] interrupted by {_signame(stop.signum)} ({counts}); summary: "
                f"{os.path.join(base, 'summary.csv')}", err=True)
        return 128 + stop.signum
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
    """summary.csv: a row per point in grid order; points still to run: status `pending`
    (the sweep still runs: at its end every point has its true state)."""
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
