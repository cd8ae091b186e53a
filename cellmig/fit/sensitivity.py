"""One model run with the forward (tangent-linear) sensitivities of the observations.

Backward Euler with a fixed step solves, at each step, R(t, U, (U − U_prev)/dt; θ) = 0.
Differentiating the converged step with respect to a parameter θ_j gives, for s = dU/dθ_j,

    J s_{n+1} = (J − ∂R/∂U) s_n − ∂R/∂θ_j,        J = ∂R/∂U + (1/dt) ∂R/∂U̇,

where J is the step's own Newton matrix: the step's KSP already holds its factorisation, so
each parameter costs one back-substitution per step (plus the right-hand side). (J − ∂R/∂U)
= (1/dt) ∂R/∂U̇ is assembled at the converged state (the assembler's rate blocks), and
∂R/∂θ_j from the terms themselves: the scene's terms are built again at θ_j + c h
(c = ±1, ±2) and their residuals at the converged state combined with the five-point
weights. That stencil is exact (to round-off) for a residual polynomial of degree ≤ 4 in
θ — every built-in parameter but E_ref and the substrate's shape enters the residual
linearly (ξ scales propulsion, γ the durotactic drive, κ the diffusion, ζ the friction, μ
the stress) — and O(h^4) ≈ 1e-12 relative otherwise.

The KSP's matrix is the Jacobian of the last Newton iterate, not of the converged state:
the difference is of the size of the last Newton update (~1e-10 relative here), far below
the 1e-5 the check against central differences asks. A step whose Newton solve took no
iteration (its KSP holds an older matrix) is solved with a fresh factorisation.

Only fixed-step backward Euler (the paper's scheme) is differentiated: adaptive steps make
the discrete map non-smooth in θ (the accepted step sizes jump), and BDF / θ-methods would
need their own tangent recurrences. Internal variables (viscoelastic laws) are not carried
through the sensitivities either; both are refused with a message.

`run_with_sensitivities(cfg, keys, times, columns)` takes picklable arguments and returns
plain arrays: it can be mapped over an executor (independent evaluations: finite-difference
checks, multi-start).
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from cellmig.config.settings import section
from cellmig.core.assembler import Assembler
from cellmig.model.parts import FREE_BOUNDARY, build_parts, terms_for

from .observables import STENCIL, Observer
from .parameters import get_value, with_values


class NotDifferentiable(ValueError):
    """A scene whose discrete map the sensitivities do not cover (said before any step)."""


def check_differentiable(cfg: dict) -> None:
    tc = section(cfg, "time")
    method = tc.method.lower()
    if method not in ("beuler", "backward_euler", "be"):
        raise NotDifferentiable(f"time.method {method!r}: cellmig fit differentiates fixed-step backward Euler "
                                "only (the paper's scheme); use --set time.method=beuler")
    if tc.adaptive:
        raise NotDifferentiable("time.adaptive is true: adaptive steps make the fitted quantities jump with the "
                                "parameters (the accepted step sizes change discontinuously), so their gradients "
                                "are not defined; fit with fixed steps (--set time.adaptive=false) and a dt that "
                                "resolves the run")


def _parameter_step(theta: float, scale: float) -> float:
    return 1e-3 * max(abs(theta), scale)


def _local(problem, vec, out=None):
    """A global vector's local array with zeros on the constrained (Dirichlet) dofs."""
    lv = problem.dm.createLocalVec()
    lv.set(0.0)
    problem.dm.globalToLocal(vec, lv, addv=PETSc.InsertMode.INSERT)
    a = lv.getArray().copy()
    lv.destroy()
    return a


def _to_global_add(problem, arr, vec):
    lv = problem.dm.createLocalVec()
    lv.setArray(arr)
    vec.set(0.0)
    problem.dm.localToGlobal(lv, vec, addv=PETSc.InsertMode.ADD)
    lv.destroy()


class SensitivityRun:
    """A Simulation stepped with the sensitivities of `keys` and the observations of `columns`
    sampled at `times` (linear interpolation between the steps around each time)."""

    def __init__(self, cfg: dict, keys, scales, times, columns, comm=MPI.COMM_WORLD, profile_x=None):
        from cellmig.model.simulation import Simulation
        check_differentiable(cfg)
        self.cfg, self.keys, self.comm = cfg, list(keys), comm
        self.times = np.asarray(sorted(set(float(t) for t in times)))
        t_end = float(cfg["time"]["end"])
        if len(self.times) and (self.times[0] < 0 or self.times[-1] > t_end * (1 + 1e-12)):
            raise ValueError(f"observation times outside the run [0, {t_end:g}] s")
        self.sim = Simulation(cfg, None, comm, quiet=True)
        sim = self.sim
        a = sim.problem.assembler
        if any(t.internal_variables for t in a.terms):
            raise NotDifferentiable("the material has internal variables (a viscoelastic law): their "
                                    "sensitivities are not carried yet; fit an elastic scene")
        self.obs = Observer(sim, columns, profile_x)
        self.nobs, self.npar = self.obs.size, len(self.keys)
        region = FREE_BOUNDARY if sim.mesh.dm.hasLabel(FREE_BOUNDARY) else None
        # the scene's terms at θ_j + c h_j: ∂R/∂θ_j from their residuals
        self.variants, self.explicit = [], []
        for j, key in enumerate(self.keys):
            th = get_value(cfg, key)
            h = _parameter_step(th, scales[j] if scales is not None else 1.0)
            asm, parts_w = [], []
            for c, w in STENCIL:
                cj = with_values(cfg, [key], [th + c * h])
                parts = build_parts(cj["model"])
                A = Assembler(sim.layout, terms_for(parts, sim.mechanics, region), a.qdeg)
                A.set_internal_variables(a.internal_variables())
                asm.append((A, w / h))
                parts_w.append((parts, w / h))
            self.variants.append(asm)
            self.explicit.append(parts_w if key.startswith("model.material.") else None)
        if sim.parts.reduction.initial_values(sim.parts.material) and any(k.startswith("model.material.") for k in self.keys):
            # s(0) = ∂U0/∂θ ≠ 0 (the solid's Π0 = μ): not carried yet
            raise NotDifferentiable("the reduction's initial values depend on the material (the solid's initial "
                                    "pressure): fitting material parameters of this reduction is not supported yet")
        self.counts = {"model_runs": 0, "sensitivity_solves": 0, "fresh_factorisations": 0}

    def run(self):
        """(values (ntimes, ncolumns), derivatives (ntimes, ncolumns, nparameters), info)."""
        sim, prob = self.sim, self.sim.problem
        a = prob.assembler
        S = [prob.create_global() for _ in self.keys]
        rhs = prob.create_global()
        dR = prob.create_global()
        # a duplicate of the step's matrix: same layout and COO map
        Mrate = prob.J.duplicate()
        Xprev = sim.X.copy()
        Xdot = sim.X.duplicate()
        vals = np.full((len(self.times), self.nobs), np.nan)
        ders = np.full((len(self.times), self.nobs, self.npar), np.nan)
        dt_nominal = float(self.cfg["time"]["dt"])
        own_ksp = [None]
        state = {"t": 0.0, "g": None, "dg": None}

        def observe(U, Sl):
            where = self.obs.locate(U)
            g = self.obs.values(U, where)
            dg = self.obs.derivative(U, Sl, where)
            dg += self.obs.explicit(U, where, self.explicit)
            return g, dg

        def sample(t0, g0, dg0, t1, g1, dg1):
            sel = np.flatnonzero((self.times > t0 + 1e-9 * dt_nominal) & (self.times <= t1 + 1e-9 * dt_nominal))
            for i in sel:
                w = 0.0 if t1 == t0 else min(max((self.times[i] - t0) / (t1 - t0), 0.0), 1.0)
                vals[i] = (1 - w) * g0 + w * g1
                ders[i] = (1 - w) * dg0 + w * dg1

        U0 = sim.local_solution()
        g, dg = observe(U0, np.zeros((len(U0), self.npar)))
        at0 = np.flatnonzero(self.times <= 1e-9 * dt_nominal)
        vals[at0], ders[at0] = g, dg
        state.update(g=g, dg=dg)

        def on_step(s, step, t, dt, its):
            X = sim.X
            Xdot.waxpy(-1.0, Xprev, X)
            Xdot.scale(1.0 / dt)
            U, Ud = prob.to_local(X, t, Xdot)
            U, Ud = U.copy(), Ud.copy()
            a.set_time_step(dt)
            # (1/dt) ∂R/∂U̇ at the converged state: the rate blocks of the assembler
            v1 = a.jacobian_values(t, U, Ud, 1.0 / dt)
            v0 = a.jacobian_values(t, U, Ud, 0.0)
            Mrate.setValuesCOO(v1 - v0, addv=PETSc.InsertMode.INSERT_VALUES)
            Mrate.assemble()
            ksp = sim.integrator.linear_solver()
            if its == 0 or not sim.integrator.jacobian_is_current():
                # no Newton iteration, or a Newton that keeps its Jacobian: the step's KSP
                # holds an older matrix (its derivatives would miss the 1e-5 the check asks by far)
                ksp = self._fresh_ksp(own_ksp, v1)
            for j in range(self.npar):
                Rj = np.zeros(prob.layout.nlocal)
                for A, w in self.variants[j]:
                    A.set_time_step(dt)
                    Rj += w * A.residual(t, U, Ud)
                _to_global_add(prob, Rj, dR)
                Mrate.mult(S[j], rhs)
                rhs.axpy(-1.0, dR)
                ksp.solve(rhs, S[j])
                self.counts["sensitivity_solves"] += 1
            X.copy(Xprev)
            t0 = state["t"]
            need = np.any((self.times > t0 + 1e-9 * dt_nominal) & (self.times <= t + dt_nominal * (1 + 1e-9)))
            if need:
                Sl = np.column_stack([_local(prob, v) for v in S]) if self.npar else np.zeros((len(U), 0))
                g, dg = observe(U, Sl)
                if state["g"] is not None:
                    sample(t0, state["g"], state["dg"], t, g, dg)
                state.update(t=t, g=g, dg=dg)
            else:
                state.update(t=t, g=None, dg=None)

        try:
            info = sim.run(on_step=on_step)
        finally:
            for v in S + [rhs, dR, Xprev, Xdot]:
                v.destroy()
            Mrate.destroy()
            if own_ksp[0] is not None:
                own_ksp[0][0].destroy()
                own_ksp[0][1].destroy()
        self.counts["model_runs"] += 1
        if np.isnan(vals).any():
            missing = self.times[np.isnan(vals).any(axis=1)]
            raise RuntimeError(f"no model value at t = {missing[:3]} s (the run ended at {sim.t:g} s)")
        info = dict(info)
        info.update(self.counts)
        return vals, ders, info

    def _fresh_ksp(self, holder, v1):
        prob = self.sim.problem
        if holder[0] is None:
            M = prob.J.duplicate()
            ksp = PETSc.KSP().create(comm=prob.dm.getComm())
            ksp.setOptionsPrefix("cellmig_fit_")
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("lu")
            opts = prob.direct_solver_options()
            if "pc_factor_mat_solver_type" in opts:
                pc.setFactorSolverType(opts["pc_factor_mat_solver_type"])
            holder[0] = (ksp, M)
        ksp, M = holder[0]
        M.setValuesCOO(v1, addv=PETSc.InsertMode.INSERT_VALUES)
        M.assemble()
        ksp.setOperators(M)
        self.counts["fresh_factorisations"] += 1
        return ksp

    def destroy(self):
        self.sim.destroy()


def run_with_sensitivities(cfg: dict, keys, values, times, columns, scales=None, comm=None, profile_x=None):
    """Observations at `times` and their derivatives w.r.t. the parameters `keys` (set to
    `values`, internal units) of a run of `cfg`: the history `columns`, then σ_xx at the
    current positions `profile_x` (strips). Picklable in, plain arrays out."""
    comm = comm or MPI.COMM_WORLD
    c = with_values(cfg, keys, values)
    r = SensitivityRun(c, keys, scales, times, columns, comm, profile_x)
    try:
        return r.run()
    finally:
        r.destroy()


def run_observations(cfg: dict, keys, values, times, columns, comm=None, profile_x=None):
    """The observations alone (no sensitivities): one plain run."""
    return run_with_sensitivities(with_values(cfg, keys, values), [], [], times, columns, comm=comm,
                                  profile_x=profile_x)[0]
