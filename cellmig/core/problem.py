"""A discrete problem: layout + assembler + the thin PETSc callbacks (dolfinx style).

The callbacks only move data: gather the global vector into a ghosted local array, write
the Dirichlet values (PETSc's globalToLocal never writes constrained entries), call the
assembler, and scatter back with ADD. A term that meets an inadmissible state (an element
turned inside out, say) raises `DomainError`; the residual is then filled with NaN, which
SNES reports as a failed solve and TS answers by cutting the step.
"""
from __future__ import annotations

import math

from collections import deque
from typing import Sequence

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from . import options as petsc_options
from . import solvers
from .assembler import Assembler
from .fields import FieldLayout
from .terms import DomainError, Term  # noqa: F401  (DomainError: raised by terms, named here too)


def all_finite(a: np.ndarray) -> bool:
    """No NaN or inf in `a`: a NaN or inf anywhere makes the sum one, and a sum that
    overflows is checked whole (np.add.reduce: neither ndarray.sum's Python wrapper nor isfinite's
    temporary, for a check made at every residual and every step)."""
    return math.isfinite(np.add.reduce(a)) or bool(np.isfinite(a).all())


class Problem:
    """F(t, U, U̇) = 0 on a field layout, for TS (transient) or SNES (steady)."""

    def __init__(self, layout: FieldLayout, terms: Sequence[Term], quadrature_degree: int | None = None,
                 options_prefix: str = ""):
        self.layout = layout
        self.mesh = layout.mesh
        self.dm = layout.mesh.dm
        self.assembler = Assembler(layout, terms, quadrature_degree)
        self.J = self.assembler.create_matrix()
        self._Ul = self.dm.createLocalVec()
        self._Udl = self.dm.createLocalVec()
        self._Fl = self.dm.createLocalVec()
        # PETSc options prefix of this problem's solvers (see core/options.py): the time
        # integrator reads `prefix`, the steady solve `prefix + "steady_"`
        self.prefix = options_prefix
        # evaluations (numbered from 1) at which this rank met a domain error or a non-finite
        # residual, and the Jacobian's domain errors: a record for tests and diagnosis that
        # shows a failure decided on one rank was acted on by all
        self.residual_evaluations = 0
        self.committed_rates = np.zeros(layout.nlocal)   # U̇ of the last accepted step (local)
        self.jacobian_domain_errors = 0
        self._jacobian_set = False
        # keep_rate_part: the Jacobians keep ∂F/∂U̇ apart (core/newton.py moves their shift
        # without assembling); _parts = (values in the matrix, ∂F/∂U̇, their shift)
        self._keep_rate_part = False
        self._parts = None
        self.domain_errors: deque[int] = deque(maxlen=1000)
        pairs = set(self.assembler.pairs)
        # a field without a diagonal block (a Lagrange multiplier such as Π) makes a saddle point
        self.saddle = any((f.name, f.name) not in pairs for f in layout.fields)
        self._solver_objects = []
        self._solver_choice = None
        # the preconditioning matrix of the saddle point's iterative solver (core/augmented.py):
        # the Jacobian with its u–u block augmented; None (P = J) for every other solver
        self.augmentation = None
        self.P = None
        self._pmat = None            # the matrix the last configured solver builds its PC from
        self._P_set = False

    # scale of the Schur complement's preconditioner (× the pressure mass matrix): negative,
    # like −B A⁻¹ Bᵀ; Problem knows no material, so not −1/μ (core/solvers.py)
    schur_scale = -1.0

    def solver_choice(self) -> tuple[str, dict]:
        """("direct" | "iterative", its PETSc options): the default for this system's size
        (core/solvers.py); `solver.petsc_options` and the command line win over it. Made
        once per problem, at its first time integrator (the size, the rank count and
        CELLMIG_DIRECT_MAX_DOFS as they are then): every later integrator of the problem gets
        the same answer."""
        if self._solver_choice is None:
            self._solver_choice = solvers.choose(self.mesh.comm.Get_size(), self.layout.nglobal, self.saddle,
                                                 [f.name for f in self.layout.fields])
        kind, opts = self._solver_choice
        return kind, dict(opts)

    def field_positions(self) -> dict[str, np.ndarray]:
        """Each field's entries in the owned part of a global vector, sorted: the field's
        local dofs through the DM's local-to-global map, those this rank owns (constrained
        dofs map to negative indices). The same indices as the DM's field decomposition
        (core/solvers.field_index_sets; tests/test_newton.py compares them on 1 and 2 ranks),
        without its sub-DMs, whose making is a visible part of a small strip's run
        (docs/solvers.md, "Numbers behind the code"). Local: no collective call."""
        lgmap = self.layout.lgmap
        start, end = self.J.getOwnershipRange()
        positions = {}
        mine = np.zeros(end - start, dtype=bool)
        for f in self.layout.fields:
            seen = np.zeros(self.layout.nlocal, dtype=bool)
            seen[self.layout.cell_dofs[f.name]] = True
            glob = np.asarray(lgmap.apply(np.flatnonzero(seen).astype(PETSc.IntType)), dtype=np.intp)
            mine[:] = False
            mine[glob[(glob >= start) & (glob < end)] - start] = True
            positions[f.name] = np.flatnonzero(mine)
        return positions

    def solver_options(self) -> dict:
        return self.solver_choice()[1]

    def solver_record(self, replaced: bool) -> dict:
        """For run.json: the size rule's choice, and whether options of the config or the
        command line (ksp_type, pc_type) replaced it (the solver actually used is listed
        beside it, read from PETSc's objects)."""
        return {"default": self.solver_choice()[0], "unknowns": int(self.layout.nglobal),
                "direct_max_dofs": solvers.direct_max_dofs(self.saddle, self.mesh.comm.Get_size()), "saddle_point": bool(self.saddle),
                "default_replaced": bool(replaced)}

    def direct_solver_options(self) -> dict:
        """A direct solve whatever the size (for back-substitutions that reuse a factor)."""
        return solvers.direct_options(self.mesh.comm.Get_size(), self.layout.nglobal, self.saddle)

    def configure_solver(self, ksp: PETSc.KSP, prefix: str):
        """After set-from-options: the splits, near-nullspace and Schur matrix of the default
        fieldsplit (core/solvers.py), if that is the PC in force. Kept until destroy."""
        keep = solvers.configure(ksp, self.layout, self.saddle, self.schur_scale, prefix,
                                 assembler=self.assembler, augmentation=self.augmentation)
        augmented = keep is not None and keep.augmentation is not None
        if keep is not None:
            self._solver_objects.append(keep)
            if augmented and self.P is None:
                # one augmentation (and γ) for every solver of this problem (steady and transient)
                self.augmentation = keep.augmentation
                self.P = self.assembler.create_matrix()
        self._pmat = self.P if augmented else self.J
        return keep

    @property
    def preconditioning_matrix(self) -> PETSc.Mat:
        """The matrix the solver just configured builds its preconditioner from: the augmented
        copy of J for the saddle point's augmented-Lagrangian PC, J for every other (a direct
        solve must factorise J itself)."""
        return self._pmat if self._pmat is not None else self.J

    # -- local views ---------------------------------------------------------------------
    def to_local(self, X: PETSc.Vec, t: float, Xdot: PETSc.Vec | None = None):
        self.dm.globalToLocal(X, self._Ul, addv=PETSc.InsertMode.INSERT)
        U = self._Ul.getArray()
        self.layout.insert_bc(U, t)
        Ud = None
        if Xdot is not None:
            self.dm.globalToLocal(Xdot, self._Udl, addv=PETSc.InsertMode.INSERT)
            Ud = self._Udl.getArray()
            self.layout.insert_bc(Ud, t, rates=True)
        return U, Ud

    def local_solution(self, X: PETSc.Vec, t: float) -> np.ndarray:
        return self.to_local(X, t)[0].copy()

    def set_global(self, X: PETSc.Vec, U: np.ndarray) -> None:
        """Write a local array (ghosts included) into the global vector X (owned entries)."""
        lv = self.dm.createLocalVec()
        lv.setArray(U)
        self.dm.localToGlobal(lv, X, addv=PETSc.InsertMode.INSERT)
        lv.destroy()

    def quadrature_state(self, t: float, U: np.ndarray):
        """The fields, gradients and committed internal variables at the main rule's points."""
        return self.assembler.state(t, U, None)

    def internal_variables(self) -> dict[str, np.ndarray]:
        return self.assembler.internal_variables()

    def set_internal_variables(self, values: dict[str, np.ndarray]) -> None:
        self.assembler.set_internal_variables(values)

    def create_global(self) -> PETSc.Vec:
        X = self.dm.createGlobalVec()
        X.set(0.0)
        return X

    # -- callbacks -----------------------------------------------------------------------
    def _any_rank(self, flag: bool) -> bool:
        """A decision taken inside a callback, reduced over the ranks before anyone acts on it:
        a domain error on one rank must cut the step on every rank (and every rank must make
        the same collective calls), or the ranks part ways and hang."""
        comm = self.mesh.comm
        return bool(comm.allreduce(bool(flag), op=MPI.LOR)) if comm.Get_size() > 1 else bool(flag)

    def assemble_residual(self, t, X, Xdot, F):
        """F(t, X, Ẋ) into the global vector F: the residual TS and SNES call (collective; a
        NaN residual on every rank where a term met an inadmissible state)."""
        U, Ud = self.to_local(X, t, Xdot)
        try:
            R = self.assembler.residual(t, U, Ud)
            bad = not all_finite(R)
        except DomainError:
            R, bad = None, True
        self.residual_evaluations += 1
        if bad:
            self.domain_errors.append(self.residual_evaluations)
        Fl = self._Fl.getArray()
        if R is None:
            Fl[:] = 0.0
        else:
            Fl[:] = R
        F.set(0.0)
        self.dm.localToGlobal(self._Fl, F, addv=PETSc.InsertMode.ADD)   # collective: always made
        if self._any_rank(bad):
            F.set(np.nan)   # SNES sees a NaN norm on every rank: a failed solve, the step is cut

    def commit(self) -> None:
        """After an accepted step: the internal variables of its last residual evaluation (the
        converged state) become the committed ones, and so does its rate U̇ — the time
        scheme's own discrete rate (BE, BDF, θ alike), which outputs such as the friction
        traction ζ u̇ need."""
        self.assembler.commit()
        self.committed_rates = self._Udl.getArray().copy()

    def assemble_jacobian(self, t, X, Xdot, shift, A, P=None):
        """∂F/∂X + shift ∂F/∂Ẋ into A (and the preconditioning matrix P when it is another one)."""
        separate = self._separate(A, P)
        U, Ud = self.to_local(X, t, Xdot)
        rates = np.zeros(self.assembler.nvalues) if self._keep_rate_part else None
        try:
            v = self.assembler.jacobian_values(t, U, Ud, shift, rates)
            bad = False
        except DomainError as exc:
            v, bad, exc_text = None, True, str(exc)
        else:
            exc_text = ""
        if self._any_rank(bad):
            # The tangent failed where the residual did not (a term whose Jacobian path alone
            # meets an inadmissible state): every rank keeps the last Jacobian — a lagged
            # Newton step; if Newton then fails, TS cuts the step. A zero matrix would make
            # MUMPS fail this factorisation and every later one (FACTOR_OUTMEMORY).
            self.jacobian_domain_errors += 1
            if not self._jacobian_set or (separate and not self._P_set):
                # no Jacobian to keep; a stand-in (the identity) would spoil MUMPS's analysis for
                # the rest of the run (FACTOR_OUTMEMORY / ZEROPIVOT ever after)
                raise DomainError("the Jacobian meets an inadmissible state before any Jacobian was formed"
                                  + (f" (on this rank: {exc_text})" if exc_text else " (on another rank)"))
        else:
            self._parts = (v, rates, float(shift)) if rates is not None else None
            self._set_jacobian(v, A, P)
            return
        A.assemble()
        if separate:
            P.assemble()

    @staticmethod
    def _separate(A, P) -> bool:
        """Whether P is a matrix of its own beside A (the augmented P beside J)."""
        return P is not None and P.handle != A.handle

    def _set_jacobian(self, v: np.ndarray, A, P) -> None:
        separate = self._separate(A, P)
        A.setValuesCOO(v, addv=PETSc.InsertMode.INSERT_VALUES)
        if separate:
            P.setValuesCOO(self.augmentation.values(v), addv=PETSc.InsertMode.INSERT_VALUES)
            self._P_set = True
        self._jacobian_set = True
        A.assemble()
        if separate:
            P.assemble()

    @property
    def keep_rate_part(self) -> bool:
        """Whether each Jacobian keeps its ∂F/∂U̇ part (for `reshift`); switching it either way
        drops the parts kept (they described the matrix as it was then)."""
        return self._keep_rate_part

    @keep_rate_part.setter
    def keep_rate_part(self, on: bool) -> None:
        self._keep_rate_part = bool(on)
        self._parts = None

    @property
    def jacobian_shift(self) -> float | None:
        """The shift of the Jacobian in the matrix (with keep_rate_part, once one was
        assembled; None otherwise)."""
        return self._parts[2] if self._keep_rate_part and self._parts is not None else None

    def reshift(self, shift: float, A, P=None) -> bool:
        """The last Jacobian at another shift, ∂F/∂U + shift ∂F/∂U̇ from its kept parts, into A
        (and P): no term evaluated. False where no parts are kept (assemble instead)."""
        if not self._keep_rate_part or self._parts is None:
            return False
        v, rates, s0 = self._parts
        v = v + (float(shift) - s0) * rates
        self._parts = (v, rates, float(shift))
        self._set_jacobian(v, A, P)
        return True

    # PETSc turns a Python exception in a callback into "error code 101"; keep the original
    # so that the caller can report what really went wrong.
    callback_error: BaseException | None = None

    def ifunction(self, ts, t, X, Xdot, F):
        try:
            self.assembler.set_time_step(ts.getTimeStep())
            self.assemble_residual(t, X, Xdot, F)
        except BaseException as exc:
            self.callback_error = exc
            raise

    def ijacobian(self, ts, t, X, Xdot, shift, A, P):
        try:
            self.assemble_jacobian(t, X, Xdot, shift, A, P)
        except BaseException as exc:
            self.callback_error = exc
            raise

    # -- steady solve --------------------------------------------------------------------
    def solve_steady(self, X: PETSc.Vec | None = None, t: float = 0.0, options: dict | None = None) -> PETSc.Vec:
        """Newton on F(t, U, 0) = 0. Returns the global solution (converged or raises)."""
        X = X if X is not None else self.create_global()
        snes = PETSc.SNES().create(comm=self.dm.getComm())
        snes.setDM(self.dm)
        snes.setOptionsPrefix(self.prefix + "steady_")
        opts = {"snes_rtol": 1e-12, "snes_atol": 1e-12, "snes_linesearch_type": "bt", "snes_max_it": 50,
                "snes_error_if_not_converged": True}
        opts.update(self.solver_options())
        opts.update(options or {})
        petsc_options.apply(self.prefix + "steady_", opts)
        F = X.duplicate()
        zero = X.duplicate()
        zero.set(0.0)
        snes.setFunction(lambda s, Xv, Fv: self.assemble_residual(t, Xv, zero, Fv), F)
        jac = lambda s, Xv, A, P: self.assemble_jacobian(t, Xv, zero, 0.0, A, P)  # noqa: E731
        snes.setJacobian(jac, self.J, self.J)
        snes.setFromOptions()
        self.configure_solver(snes.getKSP(), self.prefix + "steady_")
        snes.setJacobian(jac, self.J, self.preconditioning_matrix)
        snes.solve(None, X)
        self.last_newton_its = snes.getIterationNumber()
        snes.destroy()
        petsc_options.release(self.prefix + "steady_")
        F.destroy()
        zero.destroy()
        return X

    def destroy(self):
        for obj in (self.J, self.P, self._Ul, self._Udl, self._Fl):
            if obj is None:
                continue
            obj.destroy()
        for keep in self._solver_objects:
            keep.destroy()
        self._solver_objects = []
