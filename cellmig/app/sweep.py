"""`cellmig sweep`: one run per point of a parameter grid, concurrently where it can.

Every point is validated before any runs. A point whose folder holds a run completed with
the same fingerprint (resolved config, cellmig and plugin versions: provenance.py) is
skipped; the others run through `cellmig.app.executor.map_points` — here one after another (on
every MPI rank together under `mpiexec -n 2 cellmig sweep`), on `-j N` local worker
processes, or on the workers of `mpiexec -n K python -m mpi4py.futures -m cellmig sweep`.
Each point writes its own run folder from its worker; only this process writes
summary.csv (after every point that ends) and profiles.png, and prints.

Each point has a folder of its own, named after its values (point_names), the same from one
invocation to the next. SIGINT/SIGTERM stop the whole sweep (executor.Stop): no point starts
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

from cellmig.app.messages import EXIT_CONFIG, config_error, say
from cellmig.app.runner import run_config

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
    from cellmig.post.provenance import config_changes, fingerprint, fingerprint_changes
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
    """One point, in whatever process the ensemble gives it: (cfg, the keys the user gave,
    folder, argv, config) -> exit status. In a worker the config's plugin modules are imported first (their types must be
    registered there too) and the run spans this process alone (executor.own_comm)."""
    cfg, given, folder, argv, config = task
    from cellmig.app import executor
    executor.prepare_point(cfg)
    # the sweep decided to (re)run it (point_status); its run.json names the sweep's config file
    code = run_config(cfg, folder, True, argv=argv, replace=True, config=config, given=given)
    if code in _SIGNAL_EXITS:
        executor.point_stopped_by(code - 128)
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
    from cellmig.app.executor import usable_cores
    j = getattr(a, "jobs", 1) or 1
    return usable_cores() if j == 0 else j


class Ended(Exception):
    """The sweep ends before its points run, with exit status `code`; its one line is said."""

    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


def _refuse(message: str, code: int = EXIT_CONFIG) -> Ended:
    say(f"error: {message}", err=True)
    return Ended(code)


class Sweep:
    """One `cellmig sweep` (the command line `a`), step by step: its points (parse), its folder
    (claim), which points run (plan), running them and recording each row of summary.csv
    (run, record), and its end (report). Rank 0 decides, reads and writes; every rank runs
    the steps in the same order."""

    def __init__(self, a):
        from cellmig.app import executor
        self.a = a
        self.comm = executor.own_comm()
        self.root = self.comm.Get_rank() == 0
        self.held = self.stop = None
        self.failed = False
        self.tasks, self.todo = [], []

    # -- the points: every one validated before any runs
    def parse(self):
        try:
            axes = sweep_axes(self.a.param)
        except ValueError as exc:
            raise _refuse(str(exc)) from None
        self._executor()
        self.keys = [k for k, _ in axes]
        self.points = list(itertools.product(*[[(k, v) for v in vs] for k, vs in axes]))
        loaded = [self._load(pt) for pt in self.points]
        self.cfgs, self.given = [c for c, _ in loaded], [g for _, g in loaded]
        twice = same_points(self.points, self.cfgs)
        if twice:
            raise _refuse(twice)
        self.names = point_names(self.points)
        self.rows: list = [None] * len(self.points)

    def _executor(self):
        from cellmig.app import executor
        a = self.a
        if (getattr(a, "jobs", None) or 0) < 0:
            raise _refuse(f"-j {a.jobs}: expected a number of worker processes (0: one per core)")
        self.jobs = _jobs(a)
        self.kind = executor.executor_kind(self.jobs)
        if self.kind == "processes" and self.comm.Get_size() > 1:
            raise _refuse(f"-j {self.jobs} under mpiexec with {self.comm.Get_size()} ranks: either every point on all "
                          "ranks (no -j), or the points spread over the ranks with `mpiexec -n K python -m "
                          "mpi4py.futures -m cellmig sweep ...`")

    def _load(self, pt):
        from cellmig.config import ConfigError, load_with_given
        try:
            cfg, _, given = load_with_given(self.a.config, list(self.a.set) + [f"{k}={v}" for k, v in pt])
        except ConfigError as exc:
            raise Ended(config_error(exc)) from None
        return cfg, given

    # -- the folder: held for the sweep's life, so a second sweep or run into it is refused
    def claim(self):
        from cellmig.app import folders
        a = self.a
        self.config = os.path.realpath(a.config)
        default = os.path.join("runs", os.path.splitext(os.path.basename(a.config))[0] + "-sweep")
        # without -o: runs/<stem>-sweep, or the next free -2, -3, ... if it holds another config's sweep
        held = folders.claim_or_exit(self.comm, a.output or default, "sweep", sys.argv,
                                     force=getattr(a, "force", False), config=self.config, auto=not a.output,
                                     prepare=self._own)
        if isinstance(held, int):
            raise Ended(held)
        self.held = held
        self.base = os.path.abspath(held.path)
        self.folders = [os.path.join(self.base, n) for n in self.names]
        for m in (held.said, held.note):
            if m:
                say(f"[sweep] {m}")

    def release(self):
        if self.held is not None and self.held.lock is not None:
            self.held.lock.release()

    def _own(self, claim):
        """Under the lock, on rank 0 (folders.claim_everywhere's prepare): refuse a point folder
        that is a symbolic link (its run would replace whatever it points to, even with
        --force), then record whose sweep the folder is (folders.SWEEP_RECORD)."""
        from cellmig.app import folders
        base = os.path.abspath(claim.path)
        for name in self.names:
            d = os.path.join(base, name)
            if os.path.islink(d):
                raise folders.FolderRefused(
                    f"{os.path.join(claim.path, name)} is a symbolic link (to {os.readlink(d)}): a sweep writes a "
                    "point only into a folder of its own, never through a link; move the link away, or choose "
                    "another -o")
        folders.write_sweep_record(base, self.config, sys.argv)

    # -- which points run: those not completed with this very config and versions
    def plan(self):
        from cellmig.app import executor
        for i, cfg in enumerate(self.cfgs):
            done, why = point_status(self.folders[i], cfg) if self.root else (None, None)
            done, why = self.comm.bcast((done, why), root=0)
            say(f"[sweep] {self.names[i]}: {why}")
            if done:
                self.record(i)
            else:
                self.todo.append(i)
                self.tasks.append((cfg, self.given[i], self.folders[i], list(sys.argv), self.config))
        if self.tasks and self.kind != "serial":
            where = (f"the {executor.futures_workers()} workers of mpi4py.futures" if self.kind == "mpi4py.futures"
                     else f"{min(self.jobs, len(self.tasks))} local worker processes")
            say(f"[sweep] {len(self.tasks)} point(s) on {where}")

    # -- summary.csv, a row per point, written at once
    def record(self, i, o=None, status=None):
        """Point i's row of summary.csv (rank 0), written at once: from its run.json, or
        `status` and o.error where this sweep left none (a point not run, or stopped
        before its run began)."""
        if not self.root:
            return None
        info = self._info(i, o, status)
        s = info.get("summary") or {}
        vals = {"status": info.get("status"), "t": info.get("t"), "t_end": self.cfgs[i]["time"]["end"],
                "wall_seconds": info.get("wall_seconds"), "reason": info.get("reason") or "",
                "warnings": " | ".join(info.get("warnings") or [])}
        self.rows[i] = ([self.names[i]] + [v for _, v in self.points[i]]
                        + [vals[c] if c in vals else s.get(c) for c in SUMMARY_COLUMNS])
        self.write()
        return info

    def _info(self, i, o, status):
        if status is None and o is not None and o.interrupted:
            status = "interrupted"
        if status is not None:
            return {"status": status, "reason": o.error if o is not None else ""}
        try:
            info = json.load(open(os.path.join(self.folders[i], "run.json")))
        except (OSError, ValueError):
            return {"status": "failed", "reason": (o.error if o is not None else None) or "no run.json"}
        if o is not None and not o.ok and info.get("status") in (None, "running"):
            info = {**info, "status": "failed", "reason": o.error}
        return info

    def write(self):
        write_summary(self.base, self.keys, self.rows, self.points, self.names)

    # -- running them
    def run(self) -> int:
        from cellmig.app import executor
        from cellmig.core import options
        with executor.Stop(on_abort=self.abort) as self.stop:
            executor.map_points(run_point, self.tasks, jobs=self.jobs, petsc_options=options.command_line_tokens(),
                                on_done=self.on_done, stop=self.stop)
        return self.report()

    def on_done(self, o):
        i = self.todo[o.index]
        self.failed |= (not o.ok) or o.value != 0
        if self.kind == "serial" and o.ok and o.value in _SIGNAL_EXITS:
            self.stop.note(o.value - 128)        # the point here was stopped by a signal: so is the sweep
        if not o.started:
            self.record(i, o, status=NOT_RUN)
            return
        info = self.record(i, o)
        if not self.root:
            return
        if info.get("status") == "completed":
            # the same number as summary.csv's wall_seconds (run.json's), and the whole point's
            say(f"[sweep] {self.names[i]}: completed in {info.get('wall_seconds') or 0:.2f} s (the run's wall_seconds; "
                f"{o.seconds:.2f} s in all with its set-up and figures)")
        else:
            say(f"[sweep] {self.names[i]}: {info.get('status')}: {info.get('reason') or o.error}")

    def abort(self, signum):
        """A second signal: the sweep ends at once; summary.csv says so first."""
        if not self.root:
            return
        for i in self.todo:
            if self.rows[i] is None:
                running = _status_in(self.folders[i]) == "running"
                self.rows[i] = _row(self.names[i], self.points[i], "interrupted" if running else NOT_RUN,
                                    f"a second {_signame(signum)} ended the sweep at once")
        self.write()

    # -- the end
    def report(self) -> int:
        if self.stop.signum is not None:
            if self.root:
                self.write()
                states = [r[len(self.keys) + 1] for r in self.rows if r is not None]
                counts = ", ".join(f"{states.count(s)} {s}" for s in ("completed", "interrupted", "failed", NOT_RUN)
                                   if states.count(s))
                say(f"[sweep] interrupted by {_signame(self.stop.signum)} ({counts}); summary: "
                    f"{os.path.join(self.base, 'summary.csv')}", err=True)
            return 128 + self.stop.signum
        if self.root:
            from cellmig.post.plotting import plot_sweep, sweep_points
            done_points = sweep_points(self.base)
            if plot_sweep(self.base, done_points):
                say(f"[sweep] profiles.png: {', '.join(label for label, _ in done_points)}")
            say(f"[sweep] summary: {os.path.join(self.base, 'summary.csv')}")
        return 1 if self.failed else 0


def cmd_sweep(a):
    sweep = Sweep(a)
    try:
        sweep.parse()
        sweep.claim()
        try:
            sweep.plan()
            return sweep.run()
        finally:
            sweep.release()
    except Ended as end:
        return end.code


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
