"""`cellmig fit CONFIG --data FILE --free KEY [--free KEY2 ...] [-o DIR]` (see docs/fitting.md)."""
from __future__ import annotations

import os

EXIT_CONFIG = 2


def _fit_named(rel: str) -> bool:
    """A fit folder's own names (a run folder's fit.json would be overwritten; best_run/ is the fit's)."""
    from cellmig.app.folders import FIT_NAMES
    return rel in FIT_NAMES or rel in ("best_run", "best_run/")


class FitInterrupted(KeyboardInterrupt):
    """SIGTERM or SIGINT during a fit (its number in args[0])."""


class Progress:
    """fit.json while the fit runs: `running` from the start, each model run with its
    parameters and χ² as it ends (rewritten beside and renamed, so a kill at any moment
    leaves the previous version whole); at the end the fit's record. Rank 0 writes."""

    def __init__(self, out: str, head: dict, root: bool):
        self.path, self.root = os.path.join(out, "fit.json"), root
        self.record = {**head, "status": "running", "runs": [], "written": ["fit.json"]}
        self.write()

    def write(self):
        if not self.root:
            return
        import json
        import math

        from cellmig.core.output import atomic_write
        clean = lambda v: None if isinstance(v, float) and not math.isfinite(v) else v
        atomic_write(self.path, json.dumps(self.record, indent=2, default=clean) + "\n")

    def run(self, theta: dict, chi2, error=None):
        import math
        entry = {"run": len(self.record["runs"]) + 1, "parameters": theta,
                 "chi2": chi2 if chi2 is not None and math.isfinite(chi2) else None}
        if error:
            entry["error"] = error
        self.record["runs"].append(entry)
        self.write()

    def start_done(self, row: dict):
        self.record.setdefault("starts", []).append(row)
        self.write()

    def end(self, status: str, reason=None, **record):
        from cellmig.app.folders import now
        self.record.update(record, status=status, reason=reason, end=now())
        self.write()


def _claim(a, comm, say):
    """The fit folder, locked for the fit's life (cellmig.app.folders: a non-empty folder that is
    not a fit is refused without --force, a finished or interrupted fit too; a failed one is
    replaced); the old fit's files are removed now, so fit.json never shows a stale result.
    The folders.Claim, or the exit status after the refusal's one line (every rank alike)."""
    import sys

    from cellmig.app import folders
    out = a.output or os.path.join("runs", os.path.splitext(os.path.basename(a.config))[0] + "-fit")
    claim = folders.claim_or_exit(comm, out, "fit", sys.argv, force=a.force, config=os.path.realpath(a.config),
                                  auto=not a.output, collides=_fit_named, prepare=_clear_old_fit)
    if isinstance(claim, int):
        return claim
    if claim.said:
        say(claim.said)
    if comm.Get_rank() == 0:
        for m in (claim.note, getattr(claim.lock, "warning", None)):
            if m:
                say(m)
    return claim


def _clear_old_fit(claim) -> None:
    """Rank 0, under the lock: the files an old fit in the folder wrote, and its best run's."""
    from cellmig.app import folders
    if claim.found.kind != "fit":
        return
    folders.remove_written(claim.path, claim.found.info, own_names=lambda rel: rel in folders.FIT_NAMES)
    best = os.path.join(claim.path, "best_run")
    old = folders.inspect(best)
    if old.kind == "run":
        folders.remove_written(best, old.info)
        # its log too: every run in a folder appends to run.log, so remove_written keeps it, but
        # this best run is the old fit's own (best_run/ is in its record) and goes with it; left
        # alone it would make best_run/ a folder of other files to the new fit's best run
        for n in folders.KEPT:
            if os.path.isfile(os.path.join(best, n)) and not os.path.islink(os.path.join(best, n)):
                os.remove(os.path.join(best, n))
        try:
            os.rmdir(best)      # only if empty: files beside the run stay
        except OSError:
            pass


def cmd_fit(a) -> int:
    import signal
    import sys

    from mpi4py import MPI

    from cellmig.app.messages import load as _load, say
    from cellmig.fit import data as data_mod
    from cellmig.fit.parameters import FreeParameterError, parse_free
    from cellmig.fit.sensitivity import NotDifferentiable, check_differentiable
    comm = MPI.COMM_WORLD
    cfg, _, given = _load(a.config, a.set)
    try:
        check_differentiable(cfg)
        free = [parse_free(cfg, f) for f in a.free]
        keys = [p.key for p in free]
        if len(set(keys)) != len(keys):
            raise FreeParameterError("--free: a parameter is given twice")
        obs = data_mod.read(a.data, float(cfg["time"]["end"]))
    except (NotDifferentiable, FreeParameterError, data_mod.DataError) as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    jobs = a.jobs if a.jobs else 1
    if jobs == 0:
        from cellmig.app.executor import usable_cores
        jobs = usable_cores()
    from cellmig.app import executor
    if executor.executor_kind(jobs) == "processes" and comm.Get_size() > 1:
        say(f"error: -j {jobs} under mpiexec with {comm.Get_size()} ranks: use `mpiexec -n K python -m "
            "mpi4py.futures -m cellmig fit ...` to spread a fit's independent runs over ranks", err=True)
        return EXIT_CONFIG
    claim = _claim(a, comm, say)
    if isinstance(claim, int):
        return claim
    import cellmig
    from cellmig.app.folders import now
    head = {"cellmig": cellmig.__version__, "command": list(sys.argv), "config": os.path.realpath(a.config),
            "data": os.path.abspath(a.data), "sets": list(a.set), "free": list(a.free), "mpi_size": comm.Get_size(),
            "start": now()}
    got = {"sig": None}

    def on_signal(signum, frame):
        if got["sig"] is None:
            got["sig"] = signum
            raise FitInterrupted(signum)
    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    progress = None
    try:
        progress = Progress(claim.path, head, comm.Get_rank() == 0)
        code = _fit(a, cfg, given, free, keys, obs, jobs, comm, claim.path, progress, say)
        if got["sig"] is not None:
            # the handler's exception was caught on its way out (raised inside a solver's
            # callback it fails that call, not the fit): the fit is interrupted all the same
            raise FitInterrupted(got["sig"])
        return code
    except BaseException as exc:
        for sig in old:         # a second signal must not cut the record's last words
            signal.signal(sig, signal.SIG_IGN)
        if progress is None:
            raise
        if got["sig"] is None and not isinstance(exc, KeyboardInterrupt):
            progress.end("failed", f"{type(exc).__name__}: {exc}")
            raise
        # a signal during the best run is handled by its run (runner.execute): its number
        # comes back in FitInterrupted's argument, not through on_signal
        signum = got["sig"] or (exc.args[0] if isinstance(exc, FitInterrupted) and exc.args else signal.SIGINT)
        name = signal.Signals(signum).name
        n = len(progress.record["runs"])
        during = " during the best run, the fitted parameters recorded," if "parameters" in progress.record else ""
        progress.end("interrupted", f"{name}{during} after {n} model run(s); the runs tried are in `runs`")
        say(f"cellmig fit: interrupted by {name}{during} after {n} model run(s); fit.json has the runs tried",
            err=True)
        if comm.Get_size() > 1:
            comm.Abort(128 + signum)     # the other ranks may wait in a collective call
        return 128 + signum
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if claim.lock is not None:
            claim.lock.release()


def _fit(a, cfg, given, free, keys, obs, jobs, comm, out, progress, say) -> int:
    from cellmig.fit.fitting import FitFailure, cost_in_runs, figure, fit
    from cellmig.fit.parameters import with_values
    what = ", ".join(obs.columns) + (f"sigma_xx at {len(obs.profile_x)} positions" if len(obs.profile_x) else "")
    say(f"cellmig fit {cfg['name']!r}: {', '.join(keys)} to {obs.count} values of {what} in {a.data} -> {out}")
    from cellmig.app import executor
    from cellmig.core import options
    petsc = options.command_line_tokens()
    if a.starts > 1:
        from cellmig.app.fit_independent import multi_start
        say(f"  {a.starts} starts, on {executor.executor_kind(jobs)}")
        record, table = multi_start(cfg, free, obs, a.starts, jobs, a.max_runs, petsc, on_start=progress.start_done)
        record["starts"] = table
        for row in table:
            say("  start " + ", ".join(f"{k.split('.')[-1]} = {v:.4g}" for k, v in row["start"].items()) + ": "
                + (f"chi2 = {row['chi2']:.6g} ({row['runs']} runs)" if "chi2" in row else f"failed: {row['error']}"))
    else:
        try:
            record = fit(cfg, free, obs, comm=comm, log=say, max_evaluations=a.max_runs, on_run=progress.run)
        except FitFailure as exc:
            progress.end("failed", str(exc))
            say(f"error: {exc}", err=True)
            return 1
    if a.check_gradient:
        from cellmig.app.fit_independent import gradient_check
        theta = [record["parameters"][k]["value"] for k in keys]
        record["gradient_check"] = gc = gradient_check(cfg, free, obs, theta, jobs, comm, petsc)
        if gc.get("ok"):
            say(f"  gradient check at the fit: sensitivities vs central differences of whole runs, largest relative "
                f"difference {gc['largest']:.2e} ({gc['runs']} runs)")
        else:
            say(f"warning: the gradient check failed: {gc.get('error')}", err=True)
    plain = cost_in_runs(cfg, record, obs, comm)
    record["plain_run_seconds"] = plain
    record["cost_run_equivalents"] = record["seconds"] / plain if plain > 0 else None
    best = with_values(cfg, keys, [record["parameters"][k]["value"] for k in keys])
    from cellmig.app.runner import run_config
    run_dir = os.path.join(out, "best_run")
    # the fit's result (parameters, standard errors, covariance) is kept whatever becomes of
    # the best run: fit.json still says running until the best run ends
    progress.record.update(record, written=["fit.json", "best_run/"])
    progress.write()
    # the fit's --force reaches its best run: files a user put in best_run/ are written beside
    code = run_config(best, run_dir, True, argv=["cellmig", "run", "(fit best point)", "-o", run_dir],
                      replace=True, config=os.path.abspath(a.config), force=a.force, given=given)
    if code in (128 + 2, 128 + 15):        # a signal during the best run: it is interrupted
        raise FitInterrupted(code - 128)
    record["best_run"] = os.path.abspath(run_dir)
    status = ("converged" if record["optimiser"]["success"] else "not converged") + \
        ("" if code == 0 else f"; the best run failed (exit {code})")
    written = ["fit.json", "best_run/"]
    if comm.Get_rank() == 0:
        hist = os.path.join(run_dir, "history.csv")
        if code == 0 and os.path.exists(hist):
            figure(os.path.join(out, "fit.png"), obs, hist, record)
            written.append("fit.png")
    progress.end(status, None, **record, written=written)
    record["status"] = status
    for key, v in record["parameters"].items():
        say(f"  {key} = {v['value']:.6g} +- {v['stderr']:.3g} {v['unit'] or ''}")
    say(f"  chi2 = {record['chi2']:.6g} for {record['dof']} degrees of freedom; {record['model_runs']} model runs, "
        f"{record['sensitivity_solves']} sensitivity solves, {record['cost_run_equivalents']:.3g} run-equivalents; "
        f"{record['status']}")
    for w in record["warnings"]:
        say(f"warning: {w}", err=True)
    return 0 if code == 0 else code
