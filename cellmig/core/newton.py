"""A modified Newton for the stages of a BDF step, stopped on its update (CVODE's design).

PETSc's SNES stops on the residual (`snes_rtol`, `snes_atol` of 1e-10 by default) and, with
its line search, evaluates the residual once more after the last update: on the paper's 1D
strip a step then costs several residuals and Jacobians, and assembly is most of the run
(docs/solvers.md, "BDF steps: Newton stopped on its update"). A step's own discretisation error is far larger than such a
tolerance. This solver instead

- keeps the Jacobian (and so the factorisation of a direct solve) across iterations and
  steps; when the shift α of the stage has moved by more than `SHIFT_RTOL` from the
  Jacobian's, the Jacobian is moved to the new shift from its kept parts (J + Δα ∂F/∂U̇, where
  the caller gives `reshift`) or else assembled; a new one is assembled after `MAX_AGE`
  steps, or when Newton does not contract: then full Newton, from the modified attempt's
  last iterate where its updates fell, from the predictor where they did not (where that
  fails too, the BDF stepper hands the stage to PETSc's SNES before it cuts the step);
- stops when min(1, ρ/(1−ρ)) ‖δ‖ (ρ the contraction measured on the Jacobian in force; ‖δ‖
  itself before one is measured: ρ/(1−ρ) ‖δ‖ bounds the error left for ρ < ½, CVODE caps the
  factor at 1 likewise) is below `tolerance` relative to the size of each field
  (‖δ_f‖∞ / ‖Y_f‖∞; a field's size is its largest over the accepted steps — the iterate's own
  while it has been zero — and at least `floor`, the integrator's atol, so that a field that
  stays at zero converges and a diverging iterate loosens nothing) — a relative error per
  field, as an accuracy target is;
- makes one residual evaluation per iteration and none after the last update; where a
  term has internal variables (their trial values come from the last residual) one residual
  at the converged state keeps them consistent.

Every norm is reduced over the ranks, so every rank takes the same decisions.
"""
from __future__ import annotations

import math

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

SHIFT_RTOL = 0.3      # the Jacobian moved (or assembled) when α moved by more (CVODE's dgmax)
MAX_AGE = 20          # steps a Jacobian is kept at most (CVODE's msbp)
MAX_ITERATIONS = 4    # per attempt with the kept Jacobian (CVODE: 3 corrections)
DEAR_FACTOR_ITERATIONS = 10   # the same where a factorisation costs ~20 iterations (3D direct)
RATE_DECAY = 0.3      # CVODE's crdown: the contraction estimate falls by at most this factor an iteration
FULL_NEWTON_ABOVE = 0.3   # the attempt with a new Jacobian assembles again after a contraction slower than this
SLOW = 0.9            # a solve that contracted slower than this: a new Jacobian at the next
DIVERGENCE = 2.0      # an update larger than this × the last one: Newton is diverging


class ModifiedNewton:
    """Solve F(Y) = 0 for one BDF stage; `residual(Y, F)` and `jacobian(Y, J, P)` (assembling
    into J and P) are the stage's (the caller binds t and the shift), `ksp` solves with the
    Jacobian in force."""

    def __init__(self, ksp: PETSc.KSP, J: PETSc.Mat, P: PETSc.Mat, positions: dict[str, np.ndarray],
                 tolerance: float, comm, needs_final_residual: bool, max_iterations: int = 25,
                 floor: float = 0.0, modified_iterations: int = MAX_ITERATIONS):
        self.ksp = ksp
        self.J, self.P = J, P
        self.tolerance = float(tolerance)
        self.comm = comm
        self.needs_final_residual = bool(needs_final_residual)
        self.max_iterations = int(max_iterations)   # of the attempt with new Jacobians (SNES's snes_max_it)
        self.modified_iterations = int(modified_iterations)   # of the attempt on the Jacobian in force
        self.floor = float(floor)           # the least size of a field (the integrator's atol, internal units)
        self._shift = None                  # the shift of the Jacobian in force
        self._age = 0                       # steps since it was assembled
        self._rate = 1.0                    # the contraction estimate (CVODE's crate; 1 for a new Jacobian)
        self._slow = False                  # the last solve contracted too slowly or failed
        self._measured = None               # the contraction measured on one Jacobian in the last attempt
        self._progress = False              # the last attempt stopped early while contracting
        # `positions`: each field's entries in the owned part of a global vector; gathered in
        # one index array, each field's run of it starting at _starts
        nonempty = [p for p in positions.values() if p.size]
        self._nfields = len(positions)
        self._present = np.array([p.size > 0 for p in positions.values()], dtype=bool)
        self._order = np.concatenate(nonempty) if nonempty else np.zeros(0, dtype=np.intp)
        self._starts = np.cumsum([0] + [p.size for p in nonempty[:-1]]).astype(np.intp)
        # D's entries then Y's, gathered from [D, Y] in one index array (see _weighted)
        nowned = J.getLocalSize()[1]
        self._order2 = np.concatenate((self._order, self._order + nowned))
        self._starts2 = np.concatenate((self._starts, self._starts + self._order.size)).astype(np.intp)
        self._all_present = bool(self._present.all())
        self._size = np.zeros(self._nfields)    # each field's largest max |Y| over the accepted steps
        self._zero_sized = True                 # some field's size is 0 yet (the same on every rank)
        self._scale = None                      # η · max(size, floor) per field, once every field has a size
        self._converged = False                 # the last solve converged here (not by SNES)
        self._local = np.zeros(2 * self._nfields)
        self.assembled = 0                  # Jacobians assembled
        self.reshifted = 0                  # Jacobians moved to a new shift without assembling
        self.continued = 0                  # full Newton continued from a slow attempt's last iterate
        self.iterations = 0                 # Newton iterations, all solves
        self.residuals = 0                  # residual evaluations
        self.rescued = 0                    # solves that failed here and SNES completed (BDFStepper)
        self.last_iterations = 0            # of the last solve
        self.ksp_iterations = 0
        self._operators_set = False
        self._F = J.createVecLeft()
        self._D = J.createVecRight()
        self._Y0 = J.createVecRight()

    def record(self) -> dict:
        return {"policy": "bdf-modified-newton", "tolerance": self.tolerance, "shift_rtol": SHIFT_RTOL,
                "max_age": MAX_AGE, "modified_iterations": self.modified_iterations,
                "assembled": self.assembled, "reshifted": self.reshifted,
                "continued": self.continued, "iterations": self.iterations,
                "residuals": self.residuals, "completed_by_snes": self.rescued}

    def adopt(self, shift: float, ksp_iterations: int) -> None:
        """Another solver (SNES, after this one failed) solved the stage with `ksp_iterations`
        Krylov iterations and left its last Jacobian at `shift` in the matrices: keep it as
        the one in force."""
        self._shift, self._age, self._rate, self._slow = float(shift), 0, 1.0, False
        self.ksp_iterations += int(ksp_iterations)
        self.rescued += 1

    def next_step(self, Y: PETSc.Vec) -> None:
        """A step was accepted with the solution Y: the Jacobian in force is one step older,
        and the fields' sizes include the step's (measured here, once a step, not at every
        iteration: see _weighted) where this Newton converged its stage — the same sizes as
        its last iterate's, which were kept before; a stage SNES completed adds none."""
        self._age += 1
        if not self._converged:
            return          # a stage SNES completed: its sizes count for nothing (as they never did)
        np.maximum(self._size, self._maxima(Y), out=self._size)
        # global sizes: every rank decides alike
        self._zero_sized = bool(self._size.size) and float(np.minimum.reduce(self._size)) == 0.0
        self._scale = self.tolerance * np.maximum(self._size, self.floor)      # (_weighted's)

    def _maxima(self, V: PETSc.Vec) -> np.ndarray:
        """Each field's max |V| over the ranks (a field with no entries here: 0 on this rank)."""
        m = np.maximum.reduceat(np.abs(V.getArray(readonly=True)[self._order]), self._starts) \
            if self._order.size else None
        if m is not None and self._all_present:
            local = m                   # one entry per field, in order
        else:
            local = np.zeros(self._nfields)
            if m is not None:
                local[self._present] = m
        if self.comm.Get_size() > 1:
            local[~np.isfinite(local)] = np.inf
            self.comm.Allreduce(MPI.IN_PLACE, local, op=MPI.MAX)
        return local

    def _stale(self, shift: float) -> bool:
        return self._old() or abs(shift - self._shift) > SHIFT_RTOL * abs(self._shift)

    def _old(self) -> bool:
        """The Jacobian in force is of no use whatever the shift: none yet, too many steps
        old, or slow in the last solve."""
        return self._shift is None or self._age >= MAX_AGE or self._slow

    def _weighted(self, Y: PETSc.Vec, D: PETSc.Vec) -> float:
        """max over fields of ‖D_f‖∞ / (tolerance · size_f), reduced over the ranks; nan where a
        value is not finite on any rank. A field's size is its largest over the accepted steps
        (next_step measures it); only while some field's is still zero does the iterate's
        own size stand in, and only then is Y measured here (this is called once an iteration:
        D alone is one gather and one reduceat; D and Y, one of each for both)."""
        if not self._zero_sized:
            # every field sized: D's maxima over the ranks against η · max(size, floor), a
            # division as the loop below makes (the same bits; tests/test_newton.py); a NaN
            # or inf in D makes the result NaN, a failure
            worst = float(np.maximum.reduce(np.divide(self._maxima(D), self._scale)))
            return worst if math.isfinite(worst) else math.nan
        nf = self._nfields
        local = self._local
        if self._order.size:
            # each field's max |D| and max |Y| on this rank (a field with no entries here: 0);
            # a NaN propagates through the maxima, and so does inf
            dy = np.concatenate((D.getArray(readonly=True), Y.getArray(readonly=True)))
            m = np.maximum.reduceat(np.abs(dy[self._order2]), self._starts2)
            if self._all_present:
                local[:] = m
            else:
                local[:nf][self._present] = m[:m.size // 2]
                local[nf:][self._present] = m[m.size // 2:]
        if self.comm.Get_size() > 1:
            local[~np.isfinite(local)] = np.inf             # MPI's MAX need not propagate a NaN; inf it does
            glob = np.empty_like(local)
            self.comm.Allreduce(local, glob, op=MPI.MAX)
        else:
            glob = local
        values = glob.tolist()
        if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
            return math.nan     # (a finite sum is the common case; maxima that overflow it are not NaN)
        worst = 0.0
        for dk, accepted, yk in zip(values[:nf], self._size.tolist(), values[nf:]):
            if dk > 0.0:
                # the sizes of accepted steps: a diverging iterate must not loosen the test
                sk = max(accepted if accepted > 0.0 else yk, self.floor)
                worst = max(worst, dk / (self.tolerance * sk) if sk > 0.0 else math.inf)
        return worst

    def _assemble(self, jacobian, Y, shift):
        # the shift of what is in the matrix: the last Jacobian's where this one met a domain
        # error and the problem kept the last (None: the problem does not say)
        in_force = jacobian(Y, self.J, self.P)
        self._shift, self._age, self._rate = float(shift if in_force is None else in_force), 0, 1.0
        self.assembled += 1
        if not self._operators_set:
            self.ksp.setOperators(self.J, self.P)
            self._operators_set = True

    def solve(self, residual, jacobian, shift: float, Y: PETSc.Vec, reshift=None) -> bool:
        """Y: the predictor in, the solution out. False: no convergence (Y is then the
        predictor again), also with new Jacobians; the caller tries SNES, then cuts the step.
        `reshift(shift, J, P)`, if given, puts the Jacobian in force at another shift without
        assembling (∂F/∂U + shift ∂F/∂U̇ from its kept parts; False if it cannot): a shift
        that moved is then all a Jacobian of the right age needs (CVODE rebuilds its
        iteration matrix from the Jacobian it keeps in the same way)."""
        Y.copy(self._Y0)
        self.last_iterations = 0
        fresh = self._stale(shift)
        if fresh and not self._old() and reshift is not None and reshift(shift, self.J, self.P):
            self._shift, self._rate = float(shift), 1.0
            self.reshifted += 1
            fresh = False               # the Jacobian's state is the old one: not the predictor's
        elif fresh:                     # an old or a slow Jacobian (or a new shift): a new one here
            self._assemble(jacobian, Y, shift)
        # modified Newton on the Jacobian in force
        ok = self._iterate(residual, Y, self.modified_iterations)
        if not ok:
            # full Newton (a new Jacobian every iteration while it contracts slowly): the hard
            # stages (the polarisation's jump at t = 0). From the last iterate where the modified
            # attempt was contracting, only too slowly to finish (its last update smaller than
            # its first: that iterate is nearer the solution than the predictor, by the
            # updates' measure); from the predictor otherwise
            hint = None
            if self._progress:
                self.continued += 1
                hint = self._measured        # the modified attempt's contraction, on an older Jacobian
                self._assemble(jacobian, Y, shift)
            elif fresh:
                self._Y0.copy(Y)
                self._rate = 1.0            # the Jacobian at the predictor is still in force
            else:
                self._Y0.copy(Y)
                self._assemble(jacobian, Y, shift)
            ok = self._iterate(residual, Y, self.max_iterations, lambda: self._assemble(jacobian, Y, shift), hint)
        self._slow = not ok or (self._measured is not None and self._measured > SLOW)
        if not ok:
            self._Y0.copy(Y)
            self._converged = False
            return False
        if self.needs_final_residual:
            residual(Y, self._F)        # the internal variables' trial values at the solution
            self.residuals += 1
        self._converged = True
        return True

    def _iterate(self, residual, Y, iterations: int, reassemble=None, hint=None) -> bool:
        """Up to `iterations` Newton iterations on the Jacobian in force; `reassemble()`, if
        given, makes a new one before an iteration that follows a contraction slower than
        FULL_NEWTON_ABOVE (`hint`, if given, stands for the contraction before the second
        iteration, where none is measured yet: the contraction of the modified attempt that
        full Newton continues, measured on an older Jacobian — the new one usually contracts
        faster, and where it does not the third iteration assembles: docs/solvers.md, "BDF steps";
        tests/test_newton.py's hard start still agrees with SNES). The contraction
        kept for the next solve (`_rate`) is one measured
        on the Jacobian that stays in force (1 if none was: a quadratic full-Newton rate must
        not pass the next step's first iteration)."""
        F, D = self._F, self._D
        before = None
        rate = self._rate
        on_this = 0                     # updates made with the Jacobian in force
        kept = self._rate if reassemble is None else 1.0
        self._measured = None
        self._progress = False          # stopped early: contracting, but too slowly for `iterations`
        first = None                    # the attempt's first update (from where it started)
        for m in range(iterations):
            # full Newton (a Jacobian every iteration) until successive updates fall by
            # FULL_NEWTON_ABOVE: measured across Jacobians, Newton's own convergence
            if reassemble is not None and before is not None and \
                    (rate if m > 1 or hint is None else hint) > FULL_NEWTON_ABOVE:
                reassemble()
                on_this, kept = 0, 1.0
            residual(Y, F)
            self.residuals += 1
            if not math.isfinite(F.norm(PETSc.NormType.INFINITY)):     # a domain error (NaN on every rank)
                return False
            self.ksp.solve(F, D)
            self.ksp_iterations += self.ksp.getIterationNumber()
            self.iterations += 1
            self.last_iterations += 1
            if self.ksp.getConvergedReason() < 0:
                return False
            Y.axpy(-1.0, D)
            on_this += 1
            dnorm = self._weighted(Y, D)
            if not math.isfinite(dnorm):
                return False
            if before is not None:
                ratio = dnorm / before if before > 0 else 0.0
                rate = max(RATE_DECAY * rate, ratio)
                if on_this >= 2:            # both updates on this Jacobian
                    self._measured = ratio
                    kept = rate
                if dnorm > DIVERGENCE * before:
                    self._rate = kept
                    return False
            # the error left: ρ/(1−ρ)·‖δ‖ for a contraction ρ < ½, ‖δ‖ itself otherwise and before
            # one is measured (CVODE's min(1, ρ)·‖δ‖ with the factor 1/(1−ρ) for small ρ)
            left = dnorm * min(1.0, rate / (1.0 - rate)) if rate < 1.0 else dnorm
            if left <= 1.0:
                self._rate = kept
                return True
            if reassemble is None and before is not None and 0.0 < ratio < 1.0 and dnorm < first and \
                    math.log(left) / -math.log(ratio) > iterations - 1 - m:
                # at this contraction the Jacobian in force cannot finish within `iterations`
                # (the last of them included): stop now rather than spend the remaining ones
                # (CVODE's rate test, sooner). The updates fell (the last one below the first,
                # the predictor's), so full Newton goes on from here
                self._rate = kept
                self._progress = True
                return False
            before = dnorm
            if first is None:
                first = dnorm
        self._rate = kept
        return False

    def destroy(self):
        for v in (self._F, self._D, self._Y0):
            v.destroy()
