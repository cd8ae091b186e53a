"""Variable-step BDF (orders 1–6) owned by cellmig; PETSc's SNES (or core/newton.py) does the solves.

Why not PETSc's TSBDF: a restart must continue with the same previous steps as the
uninterrupted run, and TSBDF keeps its previous solutions, their times and its order
counter in private storage that petsc4py (3.26.1) cannot read or set — a TSBDF that is
created anew restarts at order 1 with a half step. petsc4py also has no TSAdapt object, so
the controller's state (next step, the cached step before a landing cut) is out of reach
as well. This stepper is a transcription of TSBDF + TSAdapt `basic` (same Lagrange
coefficients, the same start-up with a backward-Euler half step, the same extrapolated
Newton guess, the same error estimate and controller with TSBDF's growth clip of 2, the
same ×¼ cut after a failed solve), so that results match TSBDF's to the solver tolerance,
and its whole state is a handful of numbers and `order + 1` vectors (`export_state` /
`import_state`).

Every solve is F(t, U, α U + β) = 0 with the problem's own TS callbacks
(`Problem.ifunction` / `ijacobian`, shift α) on the SNES of the integrator's TS, so the TS's
options prefix and every SNES/KSP/PC option apply unchanged — or, where `newton` is given
(`solver.update_tolerance`), by core/newton.py's modified Newton on that SNES's KSP. The TS object is never stepped:
it carries t and dt for the callbacks (the assembler reads `ts.getTimeStep()`, the step of
backward Euler for internal variables).

TSAdapt's options under the TS's prefix (`-cellmigN_ts_ts_adapt_safety`, `_reject_safety`,
`_clip`, `_scale_solve_failed`) are honoured; atol/rtol/dt_min/dt_max come from TimeSettings.

The API is the subset of `PETSc.TS` that `TimeIntegrator.run` uses (`step`, `getTime`,
`getTimeStep`, `setTimeStep`, `getConvergedReason`, `getSNES`, ...), so the run loop is the
same for both routes.
"""
from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

_REASON = PETSc.TS.ConvergedReason
_SQRT_EPS = math.sqrt(np.finfo(float).eps)


def lagrange_values(t: float, T) -> list[float]:
    """L_k(t) of the Lagrange basis on the nodes T (the order of the products as in PETSc)."""
    n = len(T)
    out = []
    for k in range(n):
        v = 1.0
        for j in range(n):
            if j != k:
                v *= (t - T[j]) / (T[k] - T[j])
        out.append(v)
    return out


def lagrange_derivatives(t: float, T) -> list[float]:
    """L_k'(t) of the Lagrange basis on the nodes T: the BDF coefficients when t = T[0]."""
    n = len(T)
    if t == T[0]:
        return _bdf_coefficients(T)
    out = []
    for k in range(n):
        d = 0.0
        for j in range(n):
            if j == k:
                continue
            L = 1.0 / (T[k] - T[j])
            for i in range(n):
                if i != j and i != k:
                    L *= (t - T[i]) / (T[k] - T[i])
            d += L
        out.append(d)
    return out


def _bdf_coefficients(T) -> list[float]:
    """lagrange_derivatives(T[0], T), bit for bit, without its O(n³) loop (a tenth of a small
    strip's step): at t = T[0] every product over i that takes i = 0 has the factor
    (t − T[0]) = 0, so for k ≠ 0 only j = 0 remains, and for k = 0 every factor
    (t − T[i])/(T[0] − T[i]) is exactly 1. The products that remain are formed in the same
    order as there, and the terms skipped add ±0."""
    n = len(T)
    t0 = T[0]
    d0 = 0.0
    for j in range(1, n):
        d0 += 1.0 / (t0 - T[j])
    out = [d0]
    for k in range(1, n):
        L = 1.0 / (T[k] - t0)
        for i in range(1, n):
            if i != k:
                L *= (t0 - T[i]) / (T[k] - T[i])
        out.append(L)
    return out


class BDFStepper:
    """One BDF step at a time on problem's callbacks; the previous order + 1 solutions."""

    scheme = "cellmig-bdf"

    def __init__(self, ts: PETSc.TS, problem, order: int, adaptive: bool, atol: float, rtol: float,
                 dt: float, dt_min: float, dt_max: float | None, t_end: float, t_start: float,
                 max_reject: int):
        if not 1 <= order <= 6:
            raise ValueError(f"BDF order {order}: 1 to 6 exist")
        self.ts, self.problem = ts, problem
        self.order, self.adaptive = int(order), bool(adaptive)
        self.atol, self.rtol = float(atol), float(rtol)
        self.dt_min = float(dt_min)
        self.dt_max = float(dt_max) if dt_max else np.finfo(float).max
        self.t_end = float(t_end)
        self.max_reject = int(max_reject)
        self.comm = problem.dm.getComm().tompi4py()
        self.t, self.h = float(t_start), float(dt)
        self.k = 0                  # the order of the last step (TSBDF's k)
        self.restart = True         # the next step starts afresh (no previous solutions)
        self.h_cache = 0.0          # TSAdapt's next_h_cache: the step before a landing cut
        self.times: list[float] = []       # newest first: t_n, t_{n-1}, ...
        self.vecs: list[PETSc.Vec] = []
        self.reason = 0
        self.rejections = 0
        self.snes_failures = 0
        self.ksp_iterations = 0
        self.X = None
        self.jacobian_callback = None
        self.newton = None          # core/newton.py's ModifiedNewton instead of SNES, when given
        self.last_iterations = 0    # Newton iterations of the last stage solved
        # the TSAdapt options a PETSc user would give, read under the TS's prefix
        o = PETSc.Options(ts.getOptionsPrefix() or "")
        self.safety = o.getReal("ts_adapt_safety", 0.9)
        self.reject_safety = o.getReal("ts_adapt_reject_safety", 0.5)
        self.scale_failed = o.getReal("ts_adapt_scale_solve_failed", 0.25)
        clip = o.getString("ts_adapt_clip", "")
        lo, hi = (float(x) for x in clip.split(",")) if clip else (0.1, 10.0)
        self.clip = (lo, min(hi, 2.0))        # TSBDF caps the growth at 2
        self.snes = ts.getSNES()
        self._V0 = problem.create_global()
        self._Xdot = problem.create_global()
        self._F = problem.create_global()
        self._Y = problem.create_global()
        self._stage = (0.0, 0.0)    # (t, shift) of the stage being solved
        self.snes.setFunction(self._function, self._F)
        self.snes.setJacobian(self._jacobian, problem.J, problem.preconditioning_matrix)

    # -- the TS subset used by TimeIntegrator.run ------------------------------------------
    def setSolution(self, X):
        self.X = X

    def setUp(self):
        pass

    def getTime(self):
        return self.t

    def getTimeStep(self):
        return self.h

    def setTimeStep(self, h):
        self.h = float(h)

    def getConvergedReason(self):
        return self.reason

    def getSNES(self):
        return self.snes

    def getStepRejections(self):
        return self.rejections

    def getSNESFailures(self):
        return self.snes_failures

    def getKSPIterations(self):
        return self.ksp_iterations

    def destroy(self):
        for v in [self._V0, self._Xdot, self._F, self._Y] + self.vecs:
            v.destroy()
        self.vecs = []
        if self.newton is not None:
            self.newton.destroy()
            self.newton = None

    # -- SNES callbacks: F(t, U, shift·U + V0) ------------------------------------------------
    def _function(self, snes, X, F):
        t, shift = self._stage
        self._Xdot.waxpy(shift, X, self._V0)
        self.problem.ifunction(self.ts, t, X, self._Xdot, F)

    def _jacobian(self, snes, X, A, P):
        t, shift = self._stage
        self._Xdot.waxpy(shift, X, self._V0)
        # the integrator's callback (which may keep the last Jacobian: core/solvers.py) or the problem's
        (self.jacobian_callback or self.problem.ijacobian)(self.ts, t, X, self._Xdot, shift, A, P)

    def _stage_residual(self, Y, F):
        self._function(None, Y, F)

    def _stage_jacobian(self, Y, J, P):
        """Assemble the stage's Jacobian; returns the shift of what is in the matrix (None
        where the problem does not keep it)."""
        t, shift = self._stage
        self._Xdot.waxpy(shift, Y, self._V0)
        self.problem.ijacobian(self.ts, t, Y, self._Xdot, shift, J, P)
        return self.problem.jacobian_shift

    def _solve(self, t: float, times, vecs, dt_stage: float, Y) -> bool:
        """Solve the BDF stage at t on the nodes [t] + times (solutions vecs); Y: guess in, solution out."""
        alpha = lagrange_derivatives(t, [t] + list(times))
        self._V0.set(0.0)
        self._V0.maxpy(alpha[1:], list(vecs))
        self._stage = (t, alpha[0])
        self.ts.setTime(t - dt_stage)
        self.ts.setTimeStep(dt_stage)
        if self.newton is not None:
            # (reshift does nothing and says so where the problem keeps no rate parts)
            ok = self.newton.solve(self._stage_residual, self._stage_jacobian, alpha[0], Y, self.problem.reshift)
            self.last_iterations = self.newton.last_iterations
            self.ksp_iterations = self.newton.ksp_iterations
            if ok:
                if not self.newton.needs_final_residual:
                    # the rate at the solution (the last residual saw the iterate before the last update)
                    self._Xdot.waxpy(alpha[0], Y, self._V0)
                    self.problem.to_local(Y, t, self._Xdot)
                return True
            # the hard stages (the polarisation's jump at t = 0): SNES from the predictor again
            # (Y is it), with its line search, before the step is cut — a cut would change the
            # time discretisation, not only the Newton path
            self.snes.solve(None, Y)
            self.last_iterations += self.snes.getIterationNumber()
            if self.snes.getConvergedReason() < 0:
                self.newton.ksp_iterations += self.snes.getLinearSolveIterations()
                self.ksp_iterations = self.newton.ksp_iterations
                self.snes_failures += 1
                return False
            # the matrix holds SNES's last Jacobian now (the one before, at its own shift, where
            # the last met a domain error and the problem kept it)
            in_force = self.problem.jacobian_shift
            self.newton.adopt(alpha[0] if in_force is None else in_force, self.snes.getLinearSolveIterations())
            self.ksp_iterations = self.newton.ksp_iterations
            return True
        self.snes.solve(None, Y)
        self.last_iterations = self.snes.getIterationNumber()
        self.ksp_iterations += self.snes.getLinearSolveIterations()
        if self.snes.getConvergedReason() < 0:
            self.snes_failures += 1
            return False
        return True

    def _extrapolate(self, order: int, t: float, Y):
        n = min(order + 1, len(self.times))
        a = lagrange_values(t, self.times[:n])
        Y.set(0.0)
        Y.maxpy(a, self.vecs[:n])

    def _wlte(self, t: float, Y, k: int) -> tuple[float, int]:
        """TSBDF's local error estimate (BDF_k against BDF_{k+1} on the same nodes) in
        TSAdapt's weighted RMS norm; returns (norm, order of the estimate)."""
        k = min(k, len(self.times) - 1)
        T = [t] + self.times[:k + 1]
        a = lagrange_derivatives(t, T[:k + 1]) + [0.0]
        b = lagrange_derivatives(t, T)
        alpha = [(ai - bi) / a[0] for ai, bi in zip(a, b)]
        lte = np.asarray(Y.getArray(readonly=True)) * alpha[0]
        for c, v in zip(alpha[1:], self.vecs[:k + 1]):
            lte = lte + c * np.asarray(v.getArray(readonly=True))
        x = np.asarray(Y.getArray(readonly=True))
        tol = self.atol + self.rtol * np.maximum(np.abs(x), np.abs(x + lte))
        part = np.array([float(np.sum((lte / tol) ** 2)), float(x.size)])
        tot = np.zeros(2)
        self.comm.Allreduce(part, tot, op=MPI.SUM)
        return (math.sqrt(tot[0] / tot[1]) if tot[1] else 0.0), k + 1

    def _choose(self, h: float, enorm: float, order: int, accept_before: bool) -> tuple[bool, float]:
        """TSAdapt basic with TSBDF's clip [0.1, 2]."""
        safety = self.safety
        if enorm > 1.0:
            if not accept_before:
                safety *= self.reject_safety
            accept = h < (1 + _SQRT_EPS) * self.dt_min
        else:
            accept = True
        hfac = safety * enorm ** (-1.0 / order) if enorm > 0 else math.inf
        h_new = h * min(max(hfac, self.clip[0]), self.clip[1])
        return accept, min(max(h_new, self.dt_min), self.dt_max)

    def _cap_at_end(self, t: float, h: float, next_h: float) -> float:
        """TSAdaptChoose's landing on the final time (MATCHSTEP) with its step cache."""
        if self.h_cache > 0:
            if abs(h - next_h) <= 10 * np.finfo(float).eps * max(abs(h), abs(next_h)):
                next_h = self.h_cache
            elif next_h > h:
                next_h = min(next_h, 2 * self.h_cache)
        h1 = next_h
        self.h_cache = 0.0
        hmax = self.t_end - t
        if hmax > 0:
            if t + h1 > self.t_end:
                next_h = hmax
            if t + h1 < self.t_end and h1 * 2.0 > hmax:
                next_h = hmax / 2
            if t + h1 < self.t_end and h1 * 1.01 > hmax:
                next_h = hmax
        if h1 != next_h:
            self.h_cache = h1
        return next_h

    # -- one step ---------------------------------------------------------------------------
    def step(self):
        X, Y = self.X, self._Y
        self.reason = 0
        if not self.restart:
            self.k = min(self.k + 1, self.order)
        accept, rejections = True, 0
        while True:
            t0, h = self.t, self.h
            ok = True
            if self.restart:
                # TSBDF's start: a backward-Euler half step gives the second node
                self._set_previous([t0], [X])
                self.k = 1
                th = t0 + h / 2
                X.copy(Y)
                ok = self._solve(th, self.times[:1], self.vecs[:1], h / 2, Y)
                if ok:
                    self.k = min(2, self.order)
                    self._push_back(th, Y)
            if ok:
                t1 = t0 + h
                self._extrapolate(self.k - (0 if accept else 1), t1, Y)
                ok = self._solve(t1, self.times[:self.k], self.vecs[:self.k], h, Y)
            if not ok:
                self.h = h * self.scale_failed
                if self.h < self.dt_min * (1 - 1e-9):
                    # the next cut would be below the floor: the step fails here, never accepted below it
                    self.rejections += 1
                    self.reason = _REASON.DIVERGED_NONLINEAR_SOLVE
                    return
            else:
                next_h = h
                if self.adaptive:
                    enorm, order = self._wlte(t1, Y, self.k)
                    accept, next_h = self._choose(h, enorm, order, accept)
                else:
                    # fixed steps: a converged (cut) step is taken; the run's loop restores
                    # the nominal step after it. (Left False after a failed solve, the step
                    # was re-solved at the same size until max_reject: every fixed-step BDF
                    # run whose Newton failed once, e.g. a graded BDF3 start, failed.)
                    accept = True
                if accept:
                    if self.newton is not None:
                        self.newton.next_step(Y)
                    next_h = self._cap_at_end(t1, h, next_h)
                    Y.copy(X)
                    self.t = t1
                    self.h = next_h
                    self._push_front(t1, X)
                    self.restart = False
                    return
                self.h = next_h
            self.rejections += 1
            accept = False
            rejections += 1
            if rejections > self.max_reject >= 0:
                self.reason = _REASON.DIVERGED_STEP_REJECTED
                return

    # -- previous solutions------------------------------------------------------------------------
    def _keep(self) -> int:
        return self.order + 1

    def _set_previous(self, times, vecs):
        for v in self.vecs:
            v.destroy()
        self.times = [float(t) for t in times]
        self.vecs = [v.copy() for v in vecs]

    def _push_front(self, t, X):
        if len(self.vecs) >= self._keep():
            old = self.vecs.pop()
            self.times.pop()
            X.copy(old)
        else:
            old = X.copy()
        self.vecs.insert(0, old)
        self.times.insert(0, float(t))

    def _push_back(self, t, X):
        self.vecs.append(X.copy())
        self.times.append(float(t))

    # -- state for checkpoints ----------------------------------------------------------------
    def export_state(self) -> dict:
        """Scalars and the previous solutions (newest first; the first is the solution)."""
        return {"scheme": self.scheme, "order": self.order, "adaptive": self.adaptive, "t": self.t,
                "dt": self.h, "k": self.k, "restart": self.restart, "h_cache": self.h_cache,
                "times": list(self.times), "vectors": list(self.vecs)}

    def import_state(self, state: dict):
        if state.get("scheme") != self.scheme or int(state["order"]) != self.order \
                or bool(state["adaptive"]) != self.adaptive:
            raise ValueError(f"the integrator state is of {state.get('scheme')} order {state.get('order')} "
                             f"adaptive={state.get('adaptive')}, not BDF{self.order} adaptive={self.adaptive}")
        self.t, self.h = float(state["t"]), float(state["dt"])
        self.k, self.restart = int(state["k"]), bool(state["restart"])
        self.h_cache = float(state["h_cache"])
        self._set_previous(state["times"], state["vectors"])
