"""A run folder and its life: run.json, the log, progress, signals, failures, restarts.

Status in run.json: `running` while it runs, then `completed`, `failed` (with the reason,
exit status 1) or `interrupted` (SIGINT/SIGTERM: a checkpoint and a valid .pvd are
written first; exit status 130/143). An exception on one MPI rank is written to
run.json and the log by that rank, then MPI_Abort ends every rank at once.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import signal
import sys
import time
import traceback

from mpi4py import MPI

from cellmig.app.folders import now as _now
from cellmig.config.settings import settings
from cellmig.post.provenance import versions


def interactive_stdout() -> bool:
    """True only where a one-line progress display (carriage returns, ANSI erase) is safe:
    a real terminal, not 'dumb', not behind an MPI launcher."""
    try:
        tty = sys.stdout.isatty()
    except (ValueError, OSError):
        return False
    if not tty or os.environ.get("TERM", "dumb") == "dumb":
        return False
    # behind a launcher a rank's stdout is a pseudo-terminal of the launcher even when the
    # launcher's own stdout is a pipe or a file, so isatty() cannot be believed
    from cellmig.core.launcher import launched
    return not launched()


def ignore_sigpipe() -> None:
    """PETSc's signal handler turns SIGPIPE (a reader of our stdout went away: `| head`)
    into an abort; with SIGPIPE ignored a write raises BrokenPipeError instead, which the
    run folder handles by going on without stdout."""
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)


# what every run writes, whether or not it was there before (run.log: appended to)
ALWAYS_WRITTEN = ("run.json", "run.log", "config.resolved.yaml")


class RunFolder:
    """A run folder, claimed (cellmig.app.folders: the lock, and whether a run may write there)
    before anything is written into it. `force`: replace a completed or interrupted run, or
    write beside files cellmig did not write; `replace`: a sweep's own point, whose earlier
    run it decided to rerun; `config`: the config file's absolute path (recorded, and what a
    default folder is compared with); `auto`: `path` is the default folder (the next free
    numbered one is taken instead); `claimed`: a folders.Claim already made (a restart)."""

    def __init__(self, path: str, comm=MPI.COMM_WORLD, quiet: bool = False, force: bool = False,
                 replace: bool = False, config: str | None = None, auto: bool = False, claimed=None):
        self.path = os.path.abspath(path)
        self.shown = path
        self.comm = comm
        self.rank = comm.Get_rank()
        self.quiet = quiet
        self.info: dict = {}
        self._logfh = None
        self._tty = interactive_stdout()
        self._stdout_open = True
        self._last_progress = 0.0
        self.force, self.replace, self.config, self.auto = force, replace, config, auto
        self._claim = claimed
        self._before: set = set()
        self._kept: list = []

    def claim(self, restart: bool = False, argv=None):
        """Lock the folder and decide whether this run may write there (rank 0, shared with
        every rank): the folders.Claim, or the exit status after the refusal's one line."""
        if self._claim is not None:
            return self._claim
        from cellmig.app import folders
        got = folders.claim_or_exit(
            self.comm, self.shown, "restart" if restart else "run", argv or sys.argv, force=self.force,
            replace=self.replace, config=self.config, auto=self.auto and not restart)
        if isinstance(got, int):
            return got
        self._claim = got
        self.path, self.shown = os.path.abspath(self._claim.path), self._claim.path
        if self._claim.said and self.rank == 0:      # not progress: said under --quiet too
            self._emit(self._claim.said + "\n")
        return self._claim

    def release(self):
        """Let go of the folder's lock (the kernel does it too when the process ends)."""
        lock = getattr(self._claim, "lock", None)
        if lock is not None:
            lock.release()

    def open(self, argv, cfg_text_resolved: str, restart: bool = False, fingerprint: dict | None = None):
        from cellmig.app import folders
        claim = self.claim(restart, argv)
        if isinstance(claim, int):      # refused (said on rank 0, on every rank alike)
            raise SystemExit(claim)
        if self.rank == 0:
            old = self.read()
            removed = [] if restart else folders.remove_written(self.path, old)
            self._before = folders.snapshot(self.path)
            # a restart keeps its record; a run replacing another takes over the replaced run's
            # own viewer files (its config's, which remove_written leaves: not cellmig's names),
            # so that the same config's viewers may write them again
            self._kept = list(old.get(folders.KEY) or []) if restart else folders.viewer_files_left(self.path, old)
            self._logfh = open(os.path.join(self.path, "run.log"), "a")
            if claim.said:       # printed when the folder was chosen
                self.log(claim.said, echo=False)
            for m in (claim.note, getattr(claim.lock, "warning", None)):
                if m:
                    self.log(m)
            if removed:
                self.log(f"removed {len(removed)} file(s) of the earlier run: " + ", ".join(removed[:5])
                         + (", ..." if len(removed) > 5 else ""), echo=False)
            claim.note = claim.said = None      # said once: a rechosen run opens the folder again
            # a restart to a later end rewrites it too: the file always says what the folder holds
            with open(os.path.join(self.path, "config.resolved.yaml"), "w") as fh:
                fh.write(cfg_text_resolved)
            segment = {"command": argv, "start": _now(), "end": None, "mpi_size": self.comm.Get_size(),
                       "status": "running"}
            if restart:
                segments = folders.mark_killed(old.get("segments") or [_legacy_segment(old)])
                self.info = {**old, **versions(), "mpi_size": self.comm.Get_size(), "status": "running",
                             "reason": None, "command": old.get("command", argv), "segments": segments + [segment]}
            else:
                self.info = {**versions(), "mpi_size": self.comm.Get_size(), "command": argv, "config": self.config,
                             "status": "running", "reason": None, "start": segment["start"], "segments": [segment]}
            if fingerprint is not None:
                self.info["fingerprint"] = fingerprint
            self.info["end"] = None
            self.write()

    @property
    def segment(self) -> dict:
        """This invocation's entry in run.json's `segments` (one per run or restart)."""
        return self.info["segments"][-1]

    def read(self) -> dict:
        p = os.path.join(self.path, "run.json")
        try:
            return json.load(open(p))
        except (OSError, ValueError):
            return {}

    def write(self):
        from cellmig.app import folders
        from cellmig.core.output import atomic_write
        from cellmig.core.options import viewer_files
        try:      # what this run wrote so far (its config's viewer files too): what a later run here may remove
            viewers = tuple(viewer_files(self.path))
            self.info[folders.KEY] = folders.written(self.path, self._before, self._kept, ALWAYS_WRITTEN + viewers)
            if viewers:
                self.info[folders.VIEWERS_KEY] = sorted(set(viewers) | set(self.info.get(folders.VIEWERS_KEY) or ()))
        except OSError:
            pass
        atomic_write(os.path.join(self.path, "run.json"), json.dumps(self.info, indent=2, default=str))

    def finish(self, status: str, reason: str | None = None, segment: dict | None = None, **extra):
        """Final status of this segment and of the run; counts and times are the segment's
        in `segments` and their sums at the top level."""
        if self.rank == 0:
            self.info.update(status=status, reason=reason, end=_now(), **extra)
            if self.info.get("segments"):
                seg = self.segment
                seg.update(status=status, reason=reason, end=self.info["end"], **(segment or {}))
                _totals(self.info)
            try:
                self.write()
                self.log(f"status: {status}" + (f" ({reason})" if reason else ""))
            except OSError as exc:   # e.g. the disk that stopped the run is still full
                sys.stderr.write(f"cellmig: could not update {self.path}/run.json ({exc.strerror}); "
                                 f"status {status}: {reason}\n")

    def log(self, msg: str, echo: bool = True):
        if self.rank != 0:
            return
        stamp = _dt.datetime.now().strftime("%H:%M:%S")
        if self._logfh:
            self._logfh.write(f"{stamp} {msg}\n")
            self._logfh.flush()
        if echo and not self.quiet:
            self._emit(("\r\033[K" if self._tty else "") + msg + "\n")

    def _emit(self, text: str):
        """Write to stdout; if its reader has gone (a closed pipe), go on without it."""
        if not self._stdout_open:
            return
        try:
            sys.stdout.write(text)
            sys.stdout.flush()
        except (BrokenPipeError, ValueError):
            self._stdout_open = False
            try:   # later writes (and the interpreter's flush at exit) go nowhere, quietly
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
                os.close(devnull)
            except (OSError, ValueError):
                pass
            if self._logfh:
                stamp = _dt.datetime.now().strftime("%H:%M:%S")
                self._logfh.write(f"{stamp} stdout closed (its reader went away); the run goes on, "
                                  "its progress is in this log\n")
                self._logfh.flush()

    def progress(self, t, t_end, dt, its, step, wall, steps_done=None, dt_nominal=None):
        """One progress line. The ETA: with fixed steps (`dt_nominal`) the wall time per step
        so far times the steps left — a step costs about the same at any size, and a graded
        start's first steps are tiny, so the share of time done would overstate it many times
        over; else by the share of time done."""
        if self.rank != 0 or self.quiet:
            return
        frac = t / t_end if t_end else 1.0
        if dt_nominal and steps_done:
            left = max(0, math.ceil((t_end - t) / dt_nominal - 1e-9))
            eta = wall / steps_done * left
        else:
            eta = wall * (1 - frac) / frac if frac > 0 else float("nan")
        line = (f"t = {t / 3600:7.3f} h / {t_end / 3600:.3g} h  ({100 * frac:5.1f} %)  dt = {dt:.3g} s  "
                f"Newton {its}  step {step}  ETA {eta:6.1f} s")
        if self._tty:
            self._emit("\r\033[K" + line)
        elif time.perf_counter() - self._last_progress > 5.0 or frac >= 1.0 or step == 1:
            self._last_progress = time.perf_counter()
            self._emit(line + "\n")
        if self._logfh and (frac >= 1.0 or step % 100 == 0):
            self._logfh.write(line + "\n")

    def close(self):
        if self.rank == 0 and self._tty and not self.quiet:
            self._emit("\n")
        if self._logfh:
            self._logfh.close()
            self._logfh = None


SUMMED = ("wall_seconds", "newton_iterations", "krylov_iterations", "rejected_steps")


def _legacy_segment(old: dict) -> dict:
    """A run.json written before segments existed: its one segment, from its top level."""
    return {k: old.get(k) for k in ("command", "start", "end", "mpi_size", "status", "reason", "t", "steps",
                                    *SUMMED)}


def _totals(info: dict) -> None:
    """Top-level counts and times: the sums over segments (the time reached is the last's)."""
    segs = info["segments"]
    for k in ("t", "steps"):
        if segs[-1].get(k) is not None:
            info[k] = segs[-1][k]
    for k in SUMMED:
        vals = [s.get(k) for s in segs]
        if all(isinstance(v, (int, float)) for v in vals):
            info[k] = round(sum(vals), 6) if k == "wall_seconds" else sum(vals)
    timings = [s.get("timing") for s in segs]
    if all(isinstance(t, dict) for t in timings):
        info["timing"] = {k: round(sum(t.get(k, 0.0) for t in timings), 6) for k in timings[-1]}


def die_everywhere(comm, folder: RunFolder | None, exc: BaseException):
    """An error on this rank: record it, say it, and end all ranks (never a hang)."""
    msg = f"{type(exc).__name__}: {exc}"
    try:
        if folder is not None:
            p = os.path.join(folder.path, "run.json")
            info = folder.read() or {}
            info.update(status="failed", reason=f"rank {comm.Get_rank()}: {msg}", end=_now())
            with open(p + f".rank{comm.Get_rank()}", "w") as fh:
                json.dump(info, fh, indent=2, default=str)
            os.replace(p + f".rank{comm.Get_rank()}", p)
            with open(os.path.join(folder.path, "run.log"), "a") as fh:
                fh.write(traceback.format_exc())
    except Exception:
        pass
    sys.stderr.write(f"cellmig: error on rank {comm.Get_rank()}: {msg}\n")
    sys.stderr.flush()
    if comm.Get_size() > 1:
        comm.Abort(1)


class _Execution:
    """One run of a Simulation in its folder: its step hook, its counts, its endings."""

    def __init__(self, sim, folder: RunFolder, t_end: float, cfg: dict, events0: dict, sampler):
        self.sim, self.folder, self.t_end, self.cfg, self.events0, self.sampler = sim, folder, t_end, cfg, events0, sampler
        self.comm = folder.comm
        self.received = None               # the signal that came
        from cellmig.model import final_cells
        self.outlines = final_cells.Outlines(sim, t_end)
        tc = cfg["time"]
        self.dt_nominal = None if tc.get("adaptive") else float(tc["dt"])
        self.step_first = sim.step
        self.wall0 = time.perf_counter()
        self.old = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}

    def on_step(self, s, step, t, dt, its):
        self.folder.progress(t, self.t_end, dt, its, step, time.perf_counter() - self.wall0,
                             steps_done=step - self.step_first, dt_nominal=self.dt_nominal)
        self.outlines.take(s)
        if self.sampler is not None:
            self.sampler.take(s, step, t)

    def note(self, signum, frame):
        if self.received is not None:
            # a second signal: the user will not wait for the step to end (a long Newton
            # solve, a step cut many times): die now, as without a handler
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.received = signum
        self.sim.request_stop()

    def segment(self, info=None) -> dict:
        """This segment's counts and measured times (collective: PETSc's event times)."""
        from cellmig.post import provenance
        ev = provenance.event_seconds(self.comm)
        timing = {k: round(ev[k] - self.events0[k], 6) for k in ev}
        timing["output_seconds"] = round(getattr(self.sim, "output_seconds", 0.0), 6)
        if info is not None:
            timing["time_stepping_seconds"] = round(info["wall"], 6)
        out = {"t": self.sim.t, "steps": self.sim.step, "wall_seconds": round(time.perf_counter() - self.wall0, 3),
               "krylov_iterations": getattr(self.sim, "krylov_iterations", None), "timing": timing}
        if info is not None:
            out.update(newton_iterations=info.get("newton"), rejected_steps=info.get("rejected"))
        return out

    def provenance_after(self):
        from cellmig.post import provenance
        if self.comm.Get_rank() == 0 and hasattr(self.sim, "solver_info"):
            self.folder.info["solver"] = self.sim.solver_info
            rd = provenance.resolved_defaults(self.sim, getattr(self.sim, "dt_min", None))
            self.folder.info["resolved_defaults"] = rd
            _note_resolved_defaults(self.folder.path, rd)

    def petsc_log(self):
        # -log_view: PETSc's performance summary in the run folder too (a collective call,
        # made on the paths every rank takes alike)
        from cellmig.core.options import write_log_view
        return write_log_view(os.path.join(self.folder.path, "petsc_log_view.txt"), self.sim.problem.dm.getComm())

    def completed(self, info, chosen, speculation, companions) -> int:
        """After the steps: outputs, figures, the choice's confirmation and the estimate."""
        from cellmig.app import accuracy_runs
        from cellmig.post.plotting import plot_run
        from cellmig.model import final_cells
        sim, folder, cfg = self.sim, self.folder, self.cfg
        sim.write_profile(settings(cfg).output.profile_points)
        final_cells.write(sim, folder.path, self.outlines)
        sim.checkpoint()
        sim.close()
        self.petsc_log()
        seg = self.segment(info)     # the run's own counts and times; the estimate's are in error_estimate
        # the steps are done: on one process a signal from here on (or one that came during
        # the outputs) ends the choice's confirmation or the error estimate, not a step. On
        # several ranks the signal stays noted and unused: acting on it on the rank that got
        # it, in the middle of the estimate's collectives, would leave the other ranks waiting
        serial = self.comm.Get_size() == 1
        if serial:
            raise_on_signals(self.old)
        figs = []
        try:
            if serial and self.received is not None:
                raise KeyboardInterrupt(self.received)
            main = self.sampler.result(sim, self.comm, info["wall"], info["steps"]) if self.sampler else None
            # the figures first: they read the run's files, not its estimate, and are drawn
            # while the worker still runs the choice's companions
            figs = plot_run(folder.path) if settings(cfg).output.figures and self.comm.Get_rank() == 0 else []
            if speculation is not None:
                chosen = speculation.confirm(main, seconds=info["wall"])
                if chosen.rerun is not None:
                    return 0              # the caller runs the choice (speculation.chosen)
                for m in chosen.messages:
                    folder.log(m)
            error = accuracy_runs.report_for_run(cfg, companions, self.t_end, sim, chosen, folder.log, main=main)
        except KeyboardInterrupt as exc:
            return self.interrupted_after_steps(exc, seg, figs, speculation is not None and chosen is None)
        self.provenance_after()
        folder.finish("completed", None, segment=seg, summary=getattr(sim, "last_summary", {}), warnings=sim.warnings,
                      petsc_options=getattr(sim, "petsc_options", {}),
                      figures=[os.path.basename(f) for f in figs], error_estimate=error)
        return 0

    def interrupted_after_steps(self, exc, seg, figs, unconfirmed: bool) -> int:
        for sig in self.old:                 # a second signal must not cut the folder's last words
            signal.signal(sig, signal.SIG_IGN)
        signum = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
        self.provenance_after()
        if unconfirmed:
            self.sim.warnings.append("interrupted after its steps, before the accuracy choice confirmed this "
                                     "discretisation (its first candidate); run it again for the choice and the "
                                     "estimate")
        self.folder.finish("interrupted", f"{signal.Signals(signum).name} after the run's steps; its outputs are "
                           "complete, its error estimate is not", segment=seg, warnings=self.sim.warnings,
                           figures=[os.path.basename(f) for f in figs])
        return 128 + signum

    def interrupted(self, speculative: bool) -> int:
        sim = self.sim
        sim.checkpoint()
        sim.close()
        self.petsc_log()
        name = signal.Signals(self.received).name if self.received else "signal"
        seg = self.segment()
        self.provenance_after()
        if speculative:
            # the choice was not made: a restart continues this candidate and reports its error
            sim.warnings.append("interrupted before the accuracy choice confirmed this discretisation (its first "
                                "candidate); a restart continues it and reports its estimated error")
        self.folder.finish("interrupted", f"{name} at t = {sim.t:g} s (step {sim.step}); checkpoint written",
                           segment=seg, t=sim.t, steps=sim.step, warnings=sim.warnings)
        return 128 + (self.received or signal.SIGTERM)

    def failed(self, exc, speculation) -> int:
        sim = self.sim
        sim.close()
        self.petsc_log()
        if speculation is not None and self.received is None:
            raise_on_signals(self.old)    # a signal now ends the choice: the failure stands
            try:
                if speculation.confirm(failed=True, seconds=time.perf_counter() - self.wall0).rerun is not None:
                    return 1              # the caller runs the choice (speculation.chosen)
            except KeyboardInterrupt:
                pass
            for sig, h in self.old.items():
                signal.signal(sig, h)
        seg = self.segment()
        self.provenance_after()
        self.folder.finish("failed", str(exc), segment=seg, t=sim.t, steps=sim.step, warnings=sim.warnings)
        if self.comm.Get_rank() == 0:
            sys.stderr.write(f"cellmig: run failed: {exc}\n")
        return 1


def execute(sim_factory, folder: RunFolder, t_end: float, cfg: dict, restart_from: str | None = None,
            chosen=None, speculation=None, companions=None) -> int:
    """Run a Simulation to t_end in `folder`; returns the exit status. `chosen`: the
    discretisation accuracy_runs.choose_for_run picked, with its rounds. `speculation`: the
    run is the choice's first candidate (accuracy_runs.Speculation), confirmed after the
    run; where the choice is another discretisation, `speculation.chosen.rerun` says so
    and the caller runs that one (the status returned is then the candidate's)."""
    from cellmig.core.timestepping import StepFailure
    from cellmig.model.simulation import Interrupted
    from cellmig.post import provenance
    from cellmig.app import accuracy_runs
    comm = folder.comm
    companions = companions if companions is not None else accuracy_runs.Companions(comm)
    provenance.start_event_log()
    events0 = provenance.event_seconds(comm)
    sim = sim_factory()
    for w in sim.warnings:
        folder.log("warning: " + w)
    if restart_from:
        sim.restore(restart_from)
        folder.log(f"restarted from {restart_from} at t = {sim.t:g} s (step {sim.step})")
    mesh = provenance.mesh_info(sim)
    if comm.Get_rank() == 0:
        # earlier segments' warnings first; the same list object, so run.json shows every warning so far
        sim.warnings[:0] = [w for w in (folder.info.get("warnings") or []) if w not in sim.warnings]
        folder.info.update(warnings=sim.warnings, mesh=mesh, types=provenance.type_origins(cfg))
        folder.segment["t_from"] = sim.t
        folder.write()
    folder.log(f"mesh: {mesh['cells']} cells, {mesh['unknowns']} unknowns on {comm.Get_size()} rank(s)")
    from cellmig import accuracy
    # the run's own reported quantities at the report times: the error estimate's main run
    samples = settings(cfg).accuracy.samples
    sampler = accuracy_runs.RunSampler(sim, t_end, samples) if accuracy.estimate_requested(cfg) else None
    run = _Execution(sim, folder, t_end, cfg, events0, sampler)
    for sig in run.old:
        signal.signal(sig, run.note)
    try:
        # under speculation the run stops at the report times as a sampled companion does
        # (the choice takes its sample for the companion it would make: the same numbers)
        info = sim.run(t_end, on_step=run.on_step,
                       stops=sampler.marks[:-1] if speculation is not None and sampler is not None else ())
        return run.completed(info, chosen, speculation, companions)
    except Interrupted:
        return run.interrupted(speculation is not None)
    except StepFailure as exc:
        return run.failed(exc, speculation)
    finally:
        for sig, h in run.old.items():
            signal.signal(sig, h)
        folder.close()


def raise_on_signals(handlers: dict) -> None:
    """SIGINT/SIGTERM (the keys of `handlers`) raise KeyboardInterrupt(signum) from now on:
    after a run's steps there is no step to finish first (execute() restores `handlers`).
    One process only: on several ranks the rank that got the signal would stop alone."""
    def stop(signum, frame):
        raise KeyboardInterrupt(signum)
    for sig in handlers:
        signal.signal(sig, stop)


def run_config(cfg, folder_path, quiet, t_end=None, restart_from=None, argv=None, force=False, replace=False,
               config=None, auto=False, claimed=None, given=frozenset()) -> int:
    """Run `cfg` into `folder_path` (see RunFolder for force, replace, config, auto and
    claimed; `given`: the keys the user wrote, which an accuracy's choice keeps); the exit status. The folder is claimed before anything is computed or written,
    and held until the run ends."""
    from cellmig.app.executor import own_comm
    ignore_sigpipe()
    comm = own_comm()    # COMM_WORLD, but one process alone in an ensemble's worker
    folder = RunFolder(folder_path, comm, quiet=quiet, force=force, replace=replace, config=config, auto=auto,
                       claimed=claimed)
    refused = folder.claim(restart=restart_from is not None, argv=argv)
    if isinstance(refused, int):      # said on rank 0
        return refused
    try:
        return _run_claimed(cfg, folder, t_end, restart_from, argv, given)
    finally:
        folder.release()


def _run_in_folder(cfg, folder, t_end, restart_from, argv, companions, chosen=None, speculation=None, notes=()):
    """Open the folder for `cfg` and execute it there."""
    from cellmig.config import resolved_yaml
    from cellmig.model.simulation import Simulation
    from cellmig.post.provenance import fingerprint
    comm = folder.comm
    text = resolved_yaml(cfg)
    fp = fingerprint(cfg, text) if comm.Get_rank() == 0 else None
    folder.open(argv or sys.argv, text, restart=restart_from is not None, fingerprint=fp)
    folder.log(f"cellmig {cfg['name']!r} -> {folder.path}")
    for m in [*notes, *(chosen.messages if chosen else speculation.messages if speculation else ())]:
        folder.log(m)
    factory = lambda: Simulation(cfg, folder.path, comm, quiet=True, log=lambda m: folder.log(m))
    return execute(factory, folder, float(t_end if t_end is not None else cfg["time"]["end"]), cfg,
                   restart_from=restart_from, chosen=chosen, speculation=speculation, companions=companions)


def _run_claimed(cfg, folder, t_end, restart_from, argv, given) -> int:
    """choose → run → estimate: with the early worker the choice's first candidate is run at
    once beside its companions (accuracy_runs.Speculation), else the choice first."""
    from cellmig.app import accuracy_runs
    from cellmig.app.executor import early_worker
    from cellmig.app.messages import EXIT_CONFIG, say
    from cellmig.core.checkpoint import CheckpointError
    from cellmig.core.options import OptionRefused
    comm = folder.comm
    companions = accuracy_runs.Companions(comm, early_worker())
    try:
        speculation = accuracy_runs.speculate(cfg, companions, given) if restart_from is None else None
        chosen = accuracy_runs.choose_for_run(cfg, companions, given) if restart_from is None and speculation is None \
            else None
        run_cfg = speculation.cfg if speculation else chosen.cfg if chosen else cfg
        if speculation is None:
            return _run_in_folder(run_cfg, folder, t_end, restart_from, argv, companions, chosen)
        with companions.one_thread():     # the worker computes meanwhile
            code = _run_in_folder(run_cfg, folder, t_end, restart_from, argv, companions, speculation=speculation)
        again = speculation.chosen
        if again is None or again.rerun is None:
            return code
        # the candidate was not the choice: the folder is cleared and the choice run
        return _run_in_folder(again.cfg, folder, t_end, restart_from, argv, companions, again, notes=[again.rerun])
    except PermissionError as exc:
        say(f"error: {exc}", err=True)
        return 1
    except (CheckpointError, OptionRefused) as exc:   # raised on every rank alike (a checkpoint for another mesh)
        folder.finish("failed", str(exc))
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    except OSError as exc:
        return write_failed(folder, exc)
    except Exception as exc:
        if comm.Get_size() == 1:
            folder.finish("failed", f"{type(exc).__name__}: {exc}")
            say(f"error: {type(exc).__name__}: {exc}", err=True)
            return 1
        die_everywhere(comm, folder, exc)
        return 1


def write_failed(folder, exc: OSError) -> int:
    """A run stopped by a failed write: said, and recorded where the folder still exists."""
    from cellmig.app.messages import say
    # a full disk mid-run: what was written before is intact (every file is written
    # beside and renamed, the history is appended row by row); a vanished folder is not
    if not os.path.isdir(folder.path):
        msg = (f"the run folder {folder.path} was removed while the run was writing "
               f"({exc.strerror or exc} at {exc.filename or folder.path}); the run stopped")
    else:
        msg = (f"{exc.strerror or exc} while writing {exc.filename or folder.path}; the run stopped, files "
               "written before are intact")
        folder.finish("failed", msg)
    say(f"error: {msg}", err=True)
    if folder.comm.Get_size() > 1 and not getattr(exc, "on_every_rank", False):
        folder.comm.Abort(1)       # raised on some ranks only (a file rank 0 writes): end the others
    return 1


def _note_resolved_defaults(path: str, rd: dict) -> None:
    """Append to config.resolved.yaml, as comments, the values behind its null defaults."""
    items = [(k.split(".")[-1], v) for k, v in rd.items() if "." in k]
    if not items:
        return
    p = os.path.join(path, "config.resolved.yaml")
    try:
        with open(p, "a") as fh:
            fh.write("# behind the nulls above this run used: " + ", ".join(f"{k} = {v}" for k, v in items) + "\n")
    except OSError:
        pass
