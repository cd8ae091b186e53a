"""Time integration on PETSc TS → SNES → KSP/PC.

Methods: backward Euler (the paper's scheme, default), BDF of order 2–6, θ-methods
(Crank–Nicolson = θ ½). Fixed steps or adaptive (`-ts_adapt_type basic` with atol/rtol).
Fixed-step backward Euler and the θ-methods step with PETSc's TS (their state is (t, X));
BDF and adaptive backward Euler with cellmig's BDFStepper (bdf.py), a transcription of
TSBDF + TSAdapt basic whose previous steps can be exported into a checkpoint, which TSBDF's
cannot through petsc4py; `export_state` / `import_state` carry it across a restart.
A failed Newton solve cuts the step (×¼ by PETSc) instead of ending the run; with fixed
steps the nominal step is restored after a successful cut step, and a step that still
fails at `dt_min` ends the run with reason `time step failed at t = …: … down to dt_min = … converged`. Every PETSc option is
reachable: `options` is a dict of PETSc options applied under the problem's prefix ("" for
a run), and the command line wins over it (core/options.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from petsc4py import PETSc

from . import options as petsc_options
from . import solvers
from .bdf import BDFStepper
from .newton import DEAR_FACTOR_ITERATIONS, MAX_ITERATIONS, ModifiedNewton
from .problem import DomainError, Problem


@dataclass
class TimeSettings:
    t_end: float
    dt: float
    t_start: float = 0.0
    method: str = "beuler"          # beuler | bdf | theta | cn
    order: int = 2                  # for bdf
    theta: float = 0.5              # for theta
    adaptive: bool = False
    atol: float = 1e-6
    rtol: float = 1e-6
    dt_min: float | None = None     # floor for cut-backs (default dt·1e-6)
    dt_max: float | None = None
    max_steps: int = 10_000_000
    line_search: str = "auto"       # bt | basic (none) | l2 | cp | auto (core/solvers.py: bt, basic where the Jacobian is kept)
    snes_rtol: float = 1e-10
    snes_atol: float = 1e-10
    snes_max_it: int = 25
    # Newton stopped on its update relative to each field's size, the Jacobian kept across
    # steps (core/newton.py; BDF steps only); None: PETSc's SNES to snes_rtol/snes_atol
    update_tolerance: float | None = None
    options: dict = field(default_factory=dict)


class StepFailure(RuntimeError):
    pass


# PETSc's error codes a step's solve may end with (petsc/include/petscsystypes.h), in words
PETSC_ERRORS = {55: "out of memory (PETSc error 55)", 76: "an external library failed, e.g. MUMPS (PETSc error 76)",
                71: "a zero pivot or singular matrix (PETSc error 71)",
                72: "a floating-point exception (PETSc error 72)",
                91: "an iterative solve did not converge (PETSc error 91, e.g. -ksp_error_if_not_converged)"}
# how long a rank whose step raised waits for the others to agree on the step's outcome (s)
AGREE_SECONDS = 60.0


class TimeIntegrator:
    def __init__(self, problem: Problem, settings: TimeSettings):
        self.problem = problem
        self.s = settings
        comm = problem.dm.getComm()
        ts = PETSc.TS().create(comm=comm)
        ts.setDM(problem.dm)
        self.prefix = problem.prefix        # "" for a run: the command line's -snes_monitor etc. reach it
        ts.setOptionsPrefix(self.prefix)
        ts.setProblemType(PETSc.TS.ProblemType.NONLINEAR)
        ts.setEquationType(PETSc.TS.EquationType.IMPLICIT)
        self.F = problem.create_global()
        ts.setIFunction(problem.ifunction, self.F)
        self.jacobian_reuse = None          # core/solvers.py's policy, decided after set-from-options
        ts.setIJacobian(self._ijacobian, problem.J, problem.J)
        s = settings
        opts = self._method_options(s)
        opts.update(problem.solver_options())
        opts.update(solvers.newton_options(problem.mesh.dim))
        opts.update({
            "snes_rtol": s.snes_rtol, "snes_atol": s.snes_atol, "snes_stol": 1e-13, "snes_max_it": s.snes_max_it,
            "snes_linesearch_type": solvers.DEFAULT_LINE_SEARCH if s.line_search == "auto" else s.line_search,
        })
        opts.update(s.options)
        # the command line wins over the config, the config over the defaults
        self.options_in_force = petsc_options.apply(self.prefix, opts)
        given = {self.prefix + str(k).lstrip("-") for k in s.options} | petsc_options.user_options()
        # where the Jacobian will be kept across Newton iterations (core/solvers.py), the
        # line search of `auto` is none: decided on the options in force, before PETSc reads them
        db = PETSc.Options()
        mpi_comm = problem.dm.getComm().tompi4py()
        # Newton stopped on its update (core/newton.py) where asked for, the steps are BDF's
        # and the user gave no SNES option (they want PETSc's Newton, which reads them); it keeps
        # its own Jacobians, so the reuse policy below is not in force beside it
        snes_given = sorted(k for k in given if k.startswith(self.prefix + "snes_"))
        self.update_tolerance_not_used = (
            None if not s.update_tolerance else
            "the steps are not BDF's (time.method bdf, or adaptive beuler)" if not self._bdf_steps(s) else
            "the user's SNES options: " + ", ".join(snes_given) if snes_given else None)
        modified = bool(s.update_tolerance) and self.update_tolerance_not_used is None
        reuse = None if modified else solvers.jacobian_reuse(
            db.getString(self.prefix + "ksp_type", ""), db.getString(self.prefix + "pc_type", ""),
            problem.mesh.dim, given, self.prefix, mpi_comm)[0]
        if reuse is not None and s.line_search == "auto" and self.prefix + "snes_linesearch_type" not in given:
            opts["snes_linesearch_type"] = solvers.REUSE_LINE_SEARCH
            self.options_in_force = petsc_options.apply(self.prefix, opts)
        ts.setTime(s.t_start)
        ts.setTimeStep(s.dt)
        ts.setMaxTime(s.t_end)
        ts.setMaxSteps(s.max_steps)
        ts.setExactFinalTime(PETSc.TS.ExactFinalTime.MATCHSTEP)
        self.dt_min = s.dt_min if s.dt_min else s.dt * 1e-6
        ts.setMaxSNESFailures(-1)
        ts.setErrorIfStepFails(False)
        # Cut-backs are by ×¼: allow as many as it takes to reach the floor from dt (set before
        # setFromOptions, so that a user's -ts_max_step_rejections wins)
        reject = max(1, int(math.ceil(math.log(s.dt / self.dt_min) / math.log(4.0))) + 1)
        ts.setMaxStepRejections(reject)
        ts.setFromOptions()
        # the default fieldsplit's index sets, near-nullspace, Schur matrix (core/solvers.py)
        problem.configure_solver(ts.getSNES().getKSP(), self.prefix)
        ts.setIJacobian(self._ijacobian, problem.J, problem.preconditioning_matrix)
        chosen = {self.prefix + k for k in ("ksp_type", "pc_type")}
        self.solver_record = problem.solver_record(bool(chosen & given))
        # modified Newton where a factorisation is dear (3D direct solves): the Jacobian and
        # its factor are kept while Newton contracts (core/solvers.py); the record's counts
        # grow as the run goes
        ksp = ts.getSNES().getKSP()
        if modified:
            self.jacobian_reuse, why_not = None, "Newton stopped on its update keeps its own (core/newton.py)"
        else:
            self.jacobian_reuse, why_not = solvers.jacobian_reuse(ksp.getType(), ksp.getPC().getType(),
                                                                  problem.mesh.dim, given, self.prefix, mpi_comm)
        self.solver_record["jacobian_reuse"] = (self.jacobian_reuse.record() if self.jacobian_reuse
                                                else {"policy": "none", "why": why_not, "assembled": 0})
        if self.update_tolerance_not_used:
            self.solver_record["update_tolerance_not_used"] = self.update_tolerance_not_used
        self.max_reject = PETSc.Options().getInt(self.prefix + "ts_max_step_rejections", reject)   # for BDFStepper
        self.ts = ts
        self.opts = opts
        self.stepper = self._make_stepper()
        if self.stepper is not ts:
            self.stepper.jacobian_callback = self._ijacobian
            if modified:
                self.stepper.newton = self._build_modified_newton(s.update_tolerance, mpi_comm)
                self.solver_record["jacobian_reuse"] = self.stepper.newton.record()

    def modified_newton(self) -> ModifiedNewton | None:
        """The steps' Newton solver where it is core/newton.py's (else PETSc's SNES: None)."""
        return self.stepper.newton if isinstance(self.stepper, BDFStepper) else None

    def _build_modified_newton(self, tolerance: float, comm) -> ModifiedNewton:
        """core/newton.py's solver on the steps' KSP, each field's owned entries for its norms."""
        p = self.problem
        p.keep_rate_part = True         # shifts moved without assembling (core/newton.py)
        positions = p.field_positions()
        ksp = self.ts.getSNES().getKSP()
        dear = solvers.factorisation_is_dear(ksp.getType(), ksp.getPC().getType(), p.mesh.dim)
        return ModifiedNewton(ksp, p.J, p.preconditioning_matrix, positions, tolerance,
                              comm, needs_final_residual=bool(p.internal_variables()),
                              max_iterations=self.s.snes_max_it, floor=self.s.atol,
                              modified_iterations=DEAR_FACTOR_ITERATIONS if dear else MAX_ITERATIONS)

    def _ijacobian(self, ts, t, X, Xdot, shift, A, P):
        """TS's Jacobian callback: the problem's, unless the reuse policy keeps the last
        Jacobian (then the matrix is left untouched, so PETSc keeps its factor)."""
        reuse = self.jacobian_reuse
        if reuse is not None and not reuse.rebuild(ts.getSNES(), shift):
            self.solver_record["jacobian_reuse"] = reuse.record()
            return
        self.problem.ijacobian(ts, t, X, Xdot, shift, A, P)
        if reuse is not None:
            self.solver_record["jacobian_reuse"] = reuse.record()
        else:       # no policy: every call assembles (PETSc's own lag calls less often)
            rec = self.solver_record["jacobian_reuse"]
            rec["assembled"] = rec.get("assembled", 0) + 1

    def linear_solver(self) -> PETSc.KSP:
        """The KSP of the steps' Newton iterations, holding the last step's operator (the
        fit's sensitivities back-substitute with it where `jacobian_is_current`)."""
        return self.ts.getSNES().getKSP()

    def jacobian_is_current(self) -> bool:
        """Whether that operator is the Jacobian of the step's last Newton iterate: not where
        Newton keeps an older one, by core/solvers.py's reuse policy or a PETSc lag
        (snes_lag_jacobian / snes_lag_preconditioner other than 1, from the defaults, the
        config or the command line)."""
        if self.jacobian_reuse is not None or self.modified_newton() is not None:
            return False
        for key in solvers.LAG_KEYS:
            rec = self.options_in_force.get(self.prefix + key)
            if rec is not None and str(rec["value"]).strip() not in ("1", ""):
                return False
        return True

    @staticmethod
    def _bdf_steps(s: TimeSettings) -> bool:
        """Whether cellmig's BDFStepper takes the steps (see _make_stepper)."""
        m = s.method.lower()
        return m == "bdf" or (s.adaptive and m in ("beuler", "backward_euler", "be"))

    def _make_stepper(self):
        """BDF (any order, fixed or adaptive) and adaptive backward Euler (= BDF1) are
        stepped by cellmig's BDFStepper, whose whole state can be checkpointed (see
        cellmig/core/bdf.py for why not TSBDF); fixed-step backward Euler and the θ-methods
        by PETSc's TS, whose state is (t, X) alone."""
        s = self.s
        m = s.method.lower()
        if self._bdf_steps(s):
            order = s.order if m == "bdf" else 1
            return BDFStepper(self.ts, self.problem, order, s.adaptive, s.atol, s.rtol, s.dt, self.dt_min,
                              s.dt_max, s.t_end, s.t_start, self.max_reject)
        return self.ts

    def export_state(self) -> dict:
        """The integrator's state after the last accepted step: scalars (JSON-able) and, under
        "vectors", the global vectors a multistep method needs (newest first; live references)."""
        if isinstance(self.stepper, BDFStepper):
            return self.stepper.export_state()
        return {"scheme": "petsc-ts", "type": self.ts.getType(), "t": self.ts.getTime(), "vectors": []}

    def import_state(self, state: dict) -> None:
        """Continue from export_state() of an earlier run of the same scheme (a restart)."""
        if isinstance(self.stepper, BDFStepper):
            self.stepper.import_state(state)
        elif state.get("scheme") != "petsc-ts":
            raise ValueError(f"the saved integrator state is of scheme {state.get('scheme')!r}; this run "
                             f"steps with PETSc TS {self.ts.getType()!r}")

    @staticmethod
    def _method_options(s: TimeSettings) -> dict:
        m = s.method.lower()
        if m in ("beuler", "backward_euler", "be"):
            o = {"ts_type": "beuler"}
        elif m == "bdf":
            o = {"ts_type": "bdf", "ts_bdf_order": s.order}
        elif m in ("cn", "crank_nicolson"):
            o = {"ts_type": "cn"}
        elif m == "theta":
            o = {"ts_type": "theta", "ts_theta_theta": s.theta, "ts_theta_endpoint": True}
        else:
            raise ValueError(f"unknown time method {s.method!r} (beuler, bdf, cn, theta)")
        if s.adaptive:
            o.update({"ts_adapt_type": "basic", "ts_rtol": s.rtol, "ts_atol": s.atol})
            o["ts_adapt_dt_min"] = s.dt_min if s.dt_min else s.dt * 1e-6
            if s.dt_max:
                o["ts_adapt_dt_max"] = s.dt_max
        else:
            o["ts_adapt_type"] = "none"
        return o

    def run(self, X: PETSc.Vec, monitor: Callable | None = None, stops=()) -> dict:
        """Integrate from X (overwritten) to t_end. monitor(step, t, dt_taken, X, newton_its)
        after every accepted step; it returns True to stop the run there (a signal, a
        detected fault). `stops`: times the steps must land on (outputs, samples), also
        when adaptive. Returns the run's outcome (steps, Newton iterations, stopped, PETSc's
        reason, t, rejections, SNES failures); raises StepFailure if a step fails at the
        floor.

        We drive TS one TSStep at a time rather than with TSSolve: the loop then owns
        landing on t_end, restoring the nominal step after a cut-back, and stopping cleanly
        between steps, which a reason set from inside TSSolve's monitor cannot do (TSStep
        resets it)."""
        ts = self.stepper          # PETSc's TS or cellmig's BDFStepper (the same calls)
        s = self.s
        ts.setSolution(X)
        ts.setUp()
        t = ts.getTime()
        outcome = {"steps": 0, "newton": 0, "stopped": False}
        if monitor is not None:
            monitor(0, t, 0.0, X, 0)
        eps = 1e-9 * s.dt
        step = 0
        marks = sorted(float(x) for x in stops if s.t_start < x < s.t_end) + [s.t_end]
        # fixed steps after a cut step: back to the nominal step by at most 2× a step (the
        # ratio TSBDF's adaptivity allows; a variable-step BDF3 is not zero-stable at 4–16×)
        regrow_from = None
        while t < s.t_end - eps and step < s.max_steps:
            while marks and marks[0] <= t + eps:
                marks.pop(0)
            left = marks[0] - t
            dt = ts.getTimeStep() if s.adaptive else s.dt
            if left < dt * (1 + 1e-9):
                dt = left                      # land on the next mark (t_end last)
            capped = regrow_from is not None and dt > 2.0 * regrow_from
            if capped:
                dt = 2.0 * regrow_from
            rejected_before = ts.getStepRejections()
            ts.setTimeStep(dt)
            if ts is self.ts and not s.adaptive:
                # PETSc cuts a failed step by scale_solve_failed with no floor of its own: as many
                # cuts as keep the step at or above dt_min, and no more
                ts.setMaxStepRejections(self._cuts_to_floor(dt))
            failure = None
            try:
                ts.step()
            except (PETSc.Error, DomainError) as exc:
                failure = self._step_error(exc, ts, t, dt)
            stop = self.problem.callback_error
            if isinstance(stop, KeyboardInterrupt):
                # a signal handler's exception raised inside a callback: PETSc took it for a
                # failed evaluation and went on (a cut step); the signal still ends the run
                self.problem.callback_error = None
                raise stop
            failure = self._agree(failure, t)
            if failure is not None:
                raise StepFailure(failure)
            reason = ts.getConvergedReason()
            if reason < 0:
                raise StepFailure(self._floor_message(t, dt, f"TS reason {int(reason)}"))
            t_new = ts.getTime()
            if t_new - t < self.dt_min * (1 - 1e-9) <= dt:
                # a cut step below the floor (PETSc's adaptive TS cuts failed solves without
                # one): not a step of this run
                raise StepFailure(self._floor_message(t, dt, f"a step of {t_new - t:.3g} s was the only one "
                                                             "that converged"))
            its = ts.last_iterations if ts is not self.ts else ts.getSNES().getIterationNumber()
            step += 1
            outcome["steps"] = step
            outcome["newton"] += its
            self.problem.commit()
            if self.modified_newton() is not None:      # current for anything that reads it mid-run
                self.solver_record["jacobian_reuse"] = self.modified_newton().record()
            taken, t = t_new - t, t_new
            if not s.adaptive:
                regrow_from = taken if (ts.getStepRejections() > rejected_before or capped) else None
            self.ts.monitor(step, t, X)       # PETSc's own monitors (-ts_monitor, ...): the loop owns TSStep
            if monitor is not None and monitor(step, t, taken, X, its):
                outcome["stopped"] = True
                break
        self.ts.viewFromOptions("-ts_view")
        outcome["reason"] = int(ts.getConvergedReason())
        outcome["t"] = ts.getTime()
        outcome["rejected"] = ts.getStepRejections()
        outcome["snes_failures"] = ts.getSNESFailures()
        return outcome

    def _cuts_to_floor(self, dt: float) -> int:
        """The cut-backs (×scale_solve_failed) that keep a step of dt at or above dt_min,
        at most the user's -ts_max_step_rejections; 0 where dt is at the floor already."""
        scale = PETSc.Options().getReal(self.prefix + "ts_adapt_scale_solve_failed", 0.25)
        if not 0.0 < scale < 1.0 or dt <= self.dt_min:
            return 0
        cuts = int(math.floor(math.log(dt / self.dt_min) / -math.log(scale) + 1e-9))
        return max(0, min(cuts, self.max_reject)) if self.max_reject >= 0 else cuts

    def _floor_message(self, t: float, dt: float, why: str) -> str:
        return (f"time step failed at t = {t:.6g} s: no step of {dt:.3g} s or its cut-backs down to "
                f"dt_min = {self.dt_min:.3g} s converged ({why})")

    def _step_error(self, exc, ts, t: float, dt: float) -> str:
        """The failure a step's exception means. A callback's error reaches here through
        PETSc (SNES's callbacks) or directly (core/newton.py calls the problem itself); a
        DomainError is a failed step, any other callback error is raised as it is; a PETSc
        error of its own (a MUMPS factorisation or solve that failed) is a failed step."""
        err = exc if isinstance(exc, DomainError) else self.problem.callback_error
        if err is not None:
            self.problem.callback_error = None
            if isinstance(err, DomainError):
                return f"time step failed at t = {ts.getTime():.6g}: {err}"
            raise err from None
        code = getattr(exc, "ierr", None)
        what = PETSC_ERRORS.get(code, f"PETSc error {code}" if code is not None else str(exc))
        return f"time step failed at t = {t:.6g} s (dt = {dt:.3g} s): the solver failed: {what}"

    def _agree(self, failure: str | None, t: float) -> str | None:
        """The step's outcome on every rank alike: a failure on any rank (a solver error on
        one rank only, e.g. MUMPS) becomes every rank's; a rank that did not fail takes the
        lowest failing rank's message, one that did keeps its own. A failing rank waits at
        most AGREE_SECONDS for the others (one stuck inside a collective of the failed solve
        cannot answer): then its error ends the run as an error on one rank does
        (runner.die_everywhere)."""
        comm = self.problem.dm.getComm().tompi4py()
        if comm.Get_size() == 1:
            return failure
        import time
        from mpi4py import MPI
        rank = comm.Get_rank()
        mine = rank if failure is not None else comm.Get_size()
        first = np.array([mine], dtype=np.int64)
        out = np.zeros(1, dtype=np.int64)
        req = comm.Iallreduce(first, out, op=MPI.MIN)
        if failure is None:
            req.Wait()
        else:
            deadline = time.monotonic() + AGREE_SECONDS
            while not req.Test():
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{failure} (on rank {rank}; the other ranks did not reach the end of the "
                                       "step)")
                time.sleep(0.001)
        lead = int(out[0])
        if lead >= comm.Get_size():
            return None
        lead_msg = comm.bcast(failure if rank == lead else None, root=lead)
        return failure if failure is not None else lead_msg      # a rank that failed keeps its own words

    def destroy(self):
        if self.modified_newton() is not None:
            self.problem.keep_rate_part = False
        if self.stepper is not self.ts:
            self.stepper.destroy()
        self.ts.destroy()
        self.F.destroy()
        petsc_options.release(self.prefix)
