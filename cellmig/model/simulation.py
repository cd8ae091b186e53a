"""One run of a scene: the façade over set-up, time stepping, recording and checkpoints.

The path of a run (docs/architecture.md): resolved config → Scene (mesh, fields,
conditions, terms, Problem; cellmig.model.scene) → TimeIntegrator (cellmig.core.timestepping);
after each accepted step a history row (appended, flushed), fields every `output.every`
steps (.pvd rewritten each time; cellmig.post.recorder), a checkpoint every
`output.checkpoint_every` steps (cellmig.model.checkpointing), and at the end the midline
profile. Every rank makes the same collective calls in the same order; only rank 0 writes
the CSV/JSON files and prints.
"""
from __future__ import annotations

import functools
import os
import time

import numpy as np
from mpi4py import MPI

from cellmig.model import diagnostics
from cellmig.config import run_files
from cellmig.config.settings import settings, typed_section
from cellmig.model.checkpointing import Checkpointer
from cellmig.core import checkpoint
from cellmig.core import options as petsc_options
from cellmig.core.problem import all_finite
from cellmig.core.timestepping import StepFailure, TimeIntegrator, TimeSettings
from cellmig.post.recorder import Recorder
from cellmig.model.scene import Scene


class Interrupted(RuntimeError):
    pass


def graded_start(time: dict, t_from: float, t_end: float, samples: int = 8) -> list[float]:
    """The step times of a graded start (time.grading > 1, fixed steps): t_k = span·(k/m)^γ,
    m = round(γ·span/dt), so that the last graded step is about dt. After a jump at t = 0
    (the polarisation at the leading edges) uniform steps lose the scheme's order; graded
    ones keep it (on the strip BDF3 keeps order 3). Halving m (dt × 2) keeps every
    second time: the coarsened companions of the error estimate are nested. The report times
    k·end/samples inside the span are steps too (the estimate samples there), so that a run
    with outputs steps as its companions do."""
    tc = typed_section("time", time)
    g = tc.grading or 1.0
    if g <= 1.0 or tc.adaptive:
        return []
    span = tc.grading_span or tc.end / 8.0
    m = max(1, round(g * span / tc.dt))
    # span itself too: the uniform steps after it start there
    end = tc.end
    marks = [end * k / samples for k in range(1, samples) if end * k / samples < span]
    return [x for x in [span * (k / m) ** g for k in range(1, m + 1)] + marks if t_from < x < t_end]


def _timed_output(method):
    """Adds the seconds a method takes to the simulation's output_seconds (run.json)."""
    @functools.wraps(method)
    def wrapper(self, *a, **kw):
        t0 = time.perf_counter()
        try:
            return method(self, *a, **kw)
        finally:
            self.output_seconds += time.perf_counter() - t0
    return wrapper


class Simulation:
    def __init__(self, cfg: dict, outdir: str | None = None, comm=MPI.COMM_WORLD, quiet: bool = True,
                 log=None):
        self.cfg = cfg
        self.comm = comm
        self.rank = comm.Get_rank()
        self.outdir = outdir
        self.quiet = quiet
        self._log = log
        self.scene = Scene(cfg, comm)
        sc = self.scene
        # the scene's parts, under the names diagnostics, outputs and warnings read
        self.domain, self.mesh, self.reference_box = sc.domain, sc.mesh, sc.reference_box
        self.parts, self.mechanics, self.layout, self.problem = sc.parts, sc.mechanics, sc.layout, sc.problem
        self.X = sc.initial_solution()
        self.t, self.step = 0.0, 0
        self.recorder = Recorder(outdir, comm, self.layout, cfg.get("output", {})) if outdir else None
        self.checkpoints = Checkpointer(self.problem, comm)
        self.output_seconds = 0.0
        self.krylov_iterations = 0
        self.last_summary = {}
        self._stop = False
        self._warned: set = set()
        self.warnings = sc.resolution_warnings(cfg["time"])   # the runner logs them
        from cellmig.model import scene_warnings
        self.warnings += scene_warnings.at_start(self)

    # -- messages ------------------------------------------------------------------------
    def log(self, msg: str) -> None:
        if self.rank == 0:
            if self._log:
                self._log(msg)
            elif not self.quiet:
                print(msg, flush=True)

    def _check_substrate(self, s):
        """Warn once per kind when the monolayer leaves the substrate's physical range or its data."""
        if not self.mechanics:
            return
        from cellmig.model import scene_warnings
        for w in scene_warnings.during_run(self, s, self._warned):
            self.warnings.append(w)
            self.log("warning: " + w)

    def request_stop(self) -> None:
        """Stop after the step in progress (a signal handler's call): the run raises Interrupted."""
        self._stop = True

    # -- solution ------------------------------------------------------------------------
    def local_solution(self) -> np.ndarray:
        """The solution now, as a local array (ghosts included)."""
        return self.problem.local_solution(self.X, self.t)


    def summary(self, U=None, state=None) -> dict:
        U = self.local_solution() if U is None else U
        if not self.mechanics:
            return {}
        s = diagnostics.summary(self, U, state)
        lo, hi = self.reference_box
        s["disp_left"] = s["x_min"] - lo[0]
        s["disp_right"] = s["x_max"] - hi[0]
        return s

    @property
    def series(self):
        """The field series writer (None before the first run or without outputs)."""
        return self.recorder.series if self.recorder else None

    # -- run -----------------------------------------------------------------------------
    def time_settings(self, t_end: float) -> TimeSettings:
        typed = settings(self.cfg)
        tc, sc = typed.time, typed.solver
        return TimeSettings(
            t_start=self.t, t_end=t_end, dt=tc.dt, method=tc.method, order=tc.order, theta=tc.theta,
            adaptive=tc.adaptive, atol=tc.atol, rtol=tc.rtol, dt_min=tc.dt_min, dt_max=tc.dt_max,
            line_search=sc.line_search, snes_rtol=sc.snes_rtol, snes_atol=sc.snes_atol, snes_max_it=sc.snes_max_it,
            update_tolerance=sc.update_tolerance or None,
            # a config's viewer files land in the run folder (none without one), never on cellmig's
            # own files there nor on one the run did not write: core/options.py
            options=petsc_options.confine(sc.petsc_options or {}, self.outdir, self.comm,
                                          reserved=run_files.reserved, own=lambda: _recorded(self.outdir)),
        )

    @property
    def integrator(self):
        """The TimeIntegrator of the run in progress (None between runs), for an on_step
        that reuses the step's own solver (the fit's sensitivities back-substitute with its
        KSP)."""
        return self.checkpoints.live

    def run(self, t_end: float | None = None, on_step=None, stops=()) -> dict:
        """Integrate to t_end (default: time.end). on_step(sim, step, t, dt, its) after each step."""
        t_end = float(self.cfg["time"]["end"] if t_end is None else t_end)
        typed = settings(self.cfg)
        every, ck_every = typed.output.every, typed.output.checkpoint_every or 0
        self._open_outputs()
        stops = list(stops) + graded_start(self.cfg["time"], self.t, t_end, typed.accuracy.samples)
        ts = TimeIntegrator(self.problem, self.time_settings(t_end))
        if self.checkpoints.kept is not None:
            ts.import_state(self.checkpoints.kept)    # continue the previous steps (a restart)
        self.checkpoints.live = ts
        self.petsc_options = ts.options_in_force     # for run.json: what PETSc was told, and by whom
        start = time.perf_counter()
        step0 = self.step

        def monitor(step, t, dt, Xv, its):
            """After each accepted step; returns True to stop the run."""
            if step == 0:
                return False
            return self._after_step(step0 + step, t, dt, Xv, its, t_end, every, ck_every, on_step)

        self._interrupted = False
        self._failure = None
        info = self._integrate(ts, monitor, stops)
        info["wall"] = time.perf_counter() - start
        info["steps_taken"] = self.step - step0
        if self._failure:
            raise StepFailure(self._failure)
        if self._interrupted:
            raise Interrupted("stopped by a signal")
        return info

    def _after_step(self, step, t, dt, Xv, its, t_end, every, ck_every, on_step) -> bool:
        """What follows an accepted step of run (step: the run's whole count): the checks, the
        outputs, on_step; True stops the run."""
        self.step = step
        self.t = t
        rec = self.recorder
        # a stop asked for on any rank and a NaN or inf anywhere in the solution's owned
        # unknowns, reduced over the ranks in one call (on one rank none: a small strip's
        # step is short enough for a call to count). Dirichlet values are not among them: a
        # NaN from a boundary expression fails the step's residual instead (the step is
        # cut, then StepFailure)
        bad = not all_finite(Xv.getArray(readonly=True))
        flags = np.array([float(self._stop), float(bad)])
        if self.comm.Get_size() > 1:
            self.comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
        if flags[1]:
            # stop at this step; the failure is reported once the integrator returns
            self._failure = f"NaN or inf in the solution at step {self.step} (t = {t:.6g} s)"
            return True
        # the local solution and the quadrature state only where something reads them (a
        # record, a non-uniform substrate)
        reads = rec is not None or (self.mechanics and not self.parts.substrate.is_uniform)
        U = self.local_solution() if reads else None
        state = self.problem.quadrature_state(t, U) if self.mechanics and reads else None
        if state is not None:
            self._check_substrate(state)
        if rec is not None:
            self._record(self.step, dt, its, U, state)
            last = abs(t - t_end) <= 1e-9 * max(1.0, abs(t_end))
            if rec.series and (self.step % every == 0 or last):
                self._write_fields(U)
            if ck_every and self.step % ck_every == 0:
                self.checkpoint()
        if on_step:
            on_step(self, self.step, t, dt, its)
        if flags[0]:
            self._interrupted = True
            return True
        return False

    def _integrate(self, ts, monitor, stops) -> dict:
        """ts.run with what PETSc used kept for run.json and the integrator's state kept for a
        checkpoint; a failed step names the run's step count."""
        krylov_before = self.krylov_iterations
        collective_end = False
        try:
            info = ts.run(self.X, monitor, stops)
            collective_end = True
        except StepFailure as exc:
            collective_end = True          # every rank fails the same step
            raise StepFailure(f"{exc} (after step {self.step})") from None
        finally:
            # what PETSc actually used, read from its objects before they go (run.json)
            from cellmig.post.provenance import solver_info
            self.solver_info = solver_info(ts.ts)
            self.solver_info["choice"] = ts.solver_record     # direct or iterative by size (core/solvers.py)
            self.krylov_iterations = krylov_before + int(ts.stepper.getKSPIterations())
            self.dt_min = ts.dt_min
            # keeping the integrator's state and destroying the TS are collective (vectors;
            # MUMPS ends its instance on every rank): after an error on one rank only, the
            # others are waiting elsewhere and the run is about to be aborted, so leave them
            if collective_end or self.comm.Get_size() == 1:
                self.checkpoints.keep(ts)
                self.checkpoints.live = None
                ts.destroy()
        return info

    def _open_outputs(self):
        """The field writer, and at the run's start a fresh history with its row 0 (and fields)."""
        rec = self.recorder
        if rec is not None:
            rec.open_series()
        if rec is not None and self.step == 0:
            rec.open_history(fresh=True)
            self._record(0, 0.0, 0, self.local_solution())
            if rec.series:
                self._write_fields()

    # -- outputs -------------------------------------------------------------------------
    @_timed_output
    def _record(self, step, dt, its, U, state=None):
        s = self.summary(U, state)
        self.recorder.add_row({"step": step, "t": self.t, "dt": dt, "newton_its": its, **s})
        self.last_summary = s

    @_timed_output
    def _write_fields(self, U=None):
        U = self.local_solution() if U is None else U
        extras = None
        if self.mechanics:
            from cellmig.model import mechanics

            def extras(series):
                return mechanics.point_arrays(self, U, series), mechanics.cell_arrays(self, U)
        self.recorder.write_fields(self.step, self.t, U, extras)

    @_timed_output
    def write_profile(self, n: int = 201):
        if not self.mechanics:
            return None
        rows = diagnostics.profile(self, self.local_solution(), n)
        if self.recorder is not None:
            self.recorder.write_profile(rows)
        return rows

    def close(self):
        if self.recorder is not None:
            self.recorder.close()

    # -- checkpoints ---------------------------------------------------------------------
    @_timed_output
    def checkpoint(self) -> str | None:
        """Write checkpoints/last.h5 (last.npz where PETSc has no HDF5): see cellmig.model.checkpointing."""
        path = checkpoint.default_path(os.path.join(self.outdir, "checkpoints")) if self.outdir else None
        series = self.recorder.series_entries() if self.recorder else []
        return self.checkpoints.write(path, self.local_solution(), self.t, self.step, series)

    def restore(self, path: str):
        """Continue from a checkpoint (collective). Raises checkpoint.CheckpointError, on every
        rank, if the file is unreadable or does not fit this scene."""
        def integrator_for(record):
            self.t, self.step = float(record["t"]), int(record["step"])
            return TimeIntegrator(self.problem, self.time_settings(float(self.cfg["time"]["end"])))
        meta = self.checkpoints.read(path, self.X, integrator_for)
        self.t, self.step = float(meta["t"]), int(meta["step"])
        if self.recorder is not None:
            self.recorder.restore_series(meta["series"], self.t)
            self.recorder.open_history(fresh=False)
            self.recorder.truncate_history(self.step)

    def forget_integrator_state(self) -> None:
        """Start the next run afresh (order 1 for BDF), as without a previous run."""
        self.checkpoints.forget()

    def destroy(self):
        self.close()
        self.checkpoints.forget()
        self.X.destroy()
        self.problem.destroy()


def _recorded(folder: str) -> list[str]:
    """What the run folder's record (run.json `written`) says this run wrote there: a restart's
    earlier segments' files, which its viewers may write again."""
    import json
    try:
        with open(os.path.join(folder, "run.json")) as fh:
            written = json.load(fh).get("written") or []
    except (OSError, ValueError, AttributeError):
        return []
    return [e for e in written if isinstance(e, str)]
