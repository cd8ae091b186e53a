"""The 1D line kernels (cellmig/core/line_kernels.py) give the general path's numbers, and
what the assembler keeps from call to call is renewed when it must be: the reused
coefficient/load buffers, the once-per-term declaration check, the constant Dirichlet
values, the neo-Hookean tangent, the time step and the internal variables."""
import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from cellmig.core import mesh as meshes
from cellmig.core.assembler import Assembler
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.library import LinearReaction, NonlinearDiffusion, Rate, SquaredNorm
from cellmig.core.problem import Problem
from cellmig.core.terms import Contribution, Term, UndeclaredCoupling
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Strip
from cellmig.physics.substrates import Linear
from cellmig.physics.terms import Durotaxis, Friction, Momentum, PolarisationDiffusion, PolarisationRate, Propulsion
from cellmig.physics.traction_laws import LinearStiffness


class Advection(Term):
    """f0_b = c a ∂a/∂X (a plain g1 block and a g0 on a coupling between two fields)."""

    def __init__(self, a, b, c=0.7):
        self.a, self.b, self.c = a, b, c
        self.tests, self.trials = (b,), (a,)

    def evaluate(self, s, jacobian):
        out = Contribution()
        ua, ga = s.values[self.a], s.grads[self.a]
        nk = s.values[self.b].shape[-1]
        f = self.c * ua[..., :1] * ga[..., 0, :1]                       # (c, q, 1)
        out.add("f0", self.b, np.repeat(f, nk, axis=-1))
        if jacobian:
            nc, nq, nl = ua.shape
            g0 = np.zeros((nc, nq, nk, nl))
            g0[..., 0] = (self.c * ga[..., 0, 0])[..., None]
            g1 = np.zeros((nc, nq, nk, nl, 1))
            g1[..., 0, 0] = (self.c * ua[..., 0])[..., None]
            out.add_g(self.b, self.a, "g0", g0)
            out.add_g(self.b, self.a, "g1", g1)
        return out


def _strip_terms():
    red = Strip()
    mat = NeoHookean(2.5)
    sub = Linear(E0=10.0, gradient=0.02)
    law = LinearStiffness(zeta=1.0, f_ref=0.25, xi=0.008, E_ref=8.0)
    return [Momentum(red, mat, 6.0), Friction(red, 1.0, 6.0), Propulsion(red, law, sub, 6.0),
            PolarisationRate("u", "p"), PolarisationDiffusion(0.3, "u", "p"), Durotaxis(1e-3, sub, "u", "p")]


def _dense(asm, v):
    n = asm.layout.nlocal
    A = np.zeros((n, n))
    np.add.at(A, (asm.coo_rows.astype(np.intp), asm.coo_cols.astype(np.intp)), v)
    return A


def _both(make_layout, terms, rng, scale=0.05):
    """Residual and dense local Jacobian of the line kernels and of the general path."""
    out = []
    for line in (True, False):
        Assembler.line_kernels = line
        try:
            asm = Assembler(make_layout(), terms)
        finally:
            Assembler.line_kernels = True
        assert (asm.line is not None) == line
        r = np.random.default_rng(rng)
        U = scale * r.standard_normal(asm.layout.nlocal)
        Ud = r.standard_normal(asm.layout.nlocal)
        asm.set_time_step(0.5)
        out.append((asm.residual(1.0, U, Ud), _dense(asm, asm.jacobian_values(1.0, U, Ud, 3.0))))
    return out


@pytest.mark.parametrize("degree", [1, 2])
def test_line_kernels_give_the_general_path_on_the_strip(degree):
    """Every strip term (factored blocks, compact g0/g3, rate blocks, two rules for P1)."""
    lay = lambda: FieldLayout(meshes.interval(MPI.COMM_SELF, 7, -50.0, 50.0),
                              [Field("u", 1, degree), Field("p", 1, degree)])
    (R1, J1), (R0, J0) = _both(lay, _strip_terms(), 1)
    assert np.abs(R1 - R0).max() <= 1e-13 * np.abs(R0).max()
    assert np.abs(J1 - J0).max() <= 1e-13 * np.abs(J0).max()
    assert np.abs(J0).max() > 0 and np.count_nonzero(J0) > 3 * len(R0)


def test_line_kernels_give_the_general_path_with_vector_fields_and_mixed_degrees():
    """Two groups of elements (P1 scalar a, P2 vector w of 2 components): k, l > 1, g0 on
    a rectangular coupling, full g2/g3, a plain g1."""
    lay = lambda: FieldLayout(meshes.interval(MPI.COMM_SELF, 5, 0.0, 2.0), [Field("a", 1, 1), Field("w", 2, 2)])
    terms = [Rate("a"), Rate("w", 2.0), NonlinearDiffusion("w", 1.0, 0.5), NonlinearDiffusion("a", 0.3, 0.2),
             LinearReaction("a", "w", 0.8), SquaredNorm("a", "w", 0.6), Advection("a", "w")]
    (R1, J1), (R0, J0) = _both(lay, terms, 2, scale=0.5)
    assert np.abs(R1 - R0).max() <= 1e-13 * np.abs(R0).max()
    assert np.abs(J1 - J0).max() <= 1e-13 * np.abs(J0).max()


class Toggling(Term):
    """A term whose blocks and loads differ from call to call: f1 and its g3 block only on
    the first residual and the first Jacobian, f0/g0 always — what the reused buffers must
    forget."""
    tests = trials = ("c",)

    def __init__(self):
        self.calls = {False: 0, True: 0}

    def evaluate(self, s, jacobian):
        self.calls[jacobian] += 1
        first = self.calls[jacobian] == 1
        out = Contribution()
        u = s.values["c"]
        out.add("f0", "c", 2.0 * u)
        if first:
            out.add("f1", "c", 3.0 * s.grads["c"])
        if jacobian:
            out.add_g("c", "c", "g0", np.full(s.shape, 2.0))
            if first:
                out.add_g("c", "c", "g3", np.full(s.shape + (1, 1), 3.0))
        return out


def test_reused_buffers_forget_the_previous_call():
    """The line kernels reuse their coefficient and load arrays: a block or load of the
    previous call must not survive into the next (fails without the fill(0) of G and H)."""
    lay = FieldLayout(meshes.interval(MPI.COMM_SELF, 6), [Field("c", 1, 2)])
    asm = Assembler(lay, [Toggling()])
    U = np.linspace(0.0, 1.0, lay.nlocal) ** 2
    r_odd, j_odd = asm.residual(0.0, U, None), asm.jacobian_values(0.0, U, None, 1.0)
    r_even, j_even = asm.residual(0.0, U, None), asm.jacobian_values(0.0, U, None, 1.0)
    mass = Assembler(lay, [_Mass()])
    assert np.abs(r_even - mass.residual(0.0, U, None)).max() <= 1e-14 * np.abs(r_even).max()
    assert np.abs(j_even - mass.jacobian_values(0.0, U, None, 1.0)).max() <= 1e-14 * np.abs(j_even).max()
    assert np.abs(r_odd - r_even).max() > 0.1 * np.abs(r_even).max()     # the toggle did something
    assert np.abs(j_odd - j_even).max() > 0.1 * np.abs(j_even).max()


class _Mass(Term):
    tests = trials = ("c",)

    def evaluate(self, s, jacobian):
        out = Contribution()
        out.add("f0", "c", 2.0 * s.values["c"])
        if jacobian:
            out.add_g("c", "c", "g0", np.full(s.shape, 2.0))
        return out


class LateMisdeclared(Term):
    """Declares (c, c) only, and returns a block for (c, v) from its second Jacobian on."""
    tests = trials = ("c",)

    def __init__(self):
        self.jacobians = 0

    def evaluate(self, s, jacobian):
        out = Contribution()
        out.add("f0", "c", s.values["c"])
        if jacobian:
            self.jacobians += 1
            out.add_g("c", "c", "g0", np.ones(s.shape))
            if self.jacobians > 1:
                out.add_g("c", "v", "g0", np.ones(s.shape))
        return out


@pytest.mark.parametrize("dim", [1, 2])
def test_a_block_undeclared_after_the_first_call_is_still_refused(dim):
    """check_declared runs once per term; a block outside every declared coupling that a term
    returns later is still an error (not a silently dropped block), on both paths."""
    mesh = meshes.interval(MPI.COMM_SELF, 3) if dim == 1 else meshes.rectangle(MPI.COMM_SELF, 2, 2)
    lay = FieldLayout(mesh, [Field("c", 1, 1), Field("v", 1, 1)])
    term = LateMisdeclared()
    asm = Assembler(lay, [term, Rate("v")])
    U = np.zeros(lay.nlocal)
    asm.jacobian_values(0.0, U, None, 1.0)
    with pytest.raises(UndeclaredCoupling, match=r"LateMisdeclared.*\(c, v\)"):
        asm.jacobian_values(0.0, U, None, 1.0)


def test_time_dependent_dirichlet_values_are_not_cached():
    """Constant conditions are written from arrays made once; a condition of t is evaluated
    at every t (fails if every condition's values were cached)."""
    mesh = meshes.interval(MPI.COMM_SELF, 4)
    bcs = [DirichletBC("c", "left", lambda x, t: 2.0 * t), DirichletBC("c", "right", 5.0)]
    lay = FieldLayout(mesh, [Field("c", 1, 1)], bcs)
    for t in (1.0, 3.0):
        U = np.zeros(lay.nlocal)
        lay.insert_bc(U, t)
        Ud = np.zeros(lay.nlocal)
        lay.insert_bc(Ud, t, rates=True)
        (_, iL, _, _), (_, iR, _, _) = lay.bc_tables
        assert np.allclose(U[iL], 2.0 * t) and np.allclose(U[iR], 5.0)
        assert np.allclose(Ud[iL], 2.0) and np.allclose(Ud[iR], 0.0)


def test_the_neo_hookean_tangent_follows_mu():
    """The tangent is made once per (μ, points); a fit that changes μ gets the new one."""
    law = NeoHookean(2.5)
    F = np.tile(np.eye(3), (4, 1, 1))
    A1 = law.evaluate(F, True).A.copy()
    law.mu = 4.0
    r = law.evaluate(F, True)
    assert np.allclose(r.A, 4.0 / 2.5 * A1) and np.allclose(r.A_compact, 4.0 * np.eye(3))
    assert law.evaluate(np.tile(np.eye(3), (6, 1, 1)), True).A.shape == (6, 3, 3, 3, 3)


class StepAndMemory(Term):
    """f0 = u̇ + dt·u + m with m an internal variable: what set_time_step and the internal
    variables reach."""
    tests = trials = ("c",)
    internal_variables = {"m": (1,)}

    def evaluate(self, s, jacobian):
        out = Contribution()
        out.add("f0", "c", s.rates["c"] + s.dt * s.values["c"] + s.internal["m"])
        out.internal["m"] = s.internal["m"] + s.values["c"]
        return out


def test_the_time_step_and_the_internal_variables_reach_every_evaluation():
    lay = FieldLayout(meshes.interval(MPI.COMM_SELF, 4), [Field("c", 1, 2)])
    asm = Assembler(lay, [StepAndMemory()])
    U = np.ones(lay.nlocal)
    asm.set_time_step(1.0)
    r1 = asm.residual(0.0, U, None)
    asm.set_time_step(2.0)
    r2 = asm.residual(0.0, U, None)
    assert np.allclose(r2, 2.0 * r1) and np.abs(r1).max() > 0
    asm.commit()                                          # m = u = 1 at every point
    r3 = asm.residual(0.0, U, None)
    assert np.allclose(r3, 1.5 * r2)                      # ∫ (2 u + m) = 1.5 ∫ 2 u
    asm.set_internal_variables({"m": np.zeros_like(asm.internal["m"])})
    assert np.allclose(asm.residual(0.0, U, None), r2)


@pytest.mark.mpi
def test_line_kernels_give_the_general_path_on_two_ranks():
    """The assembled global residual and Jacobian of the strip on 2 ranks (ghost cells)."""
    out = []
    # one mesh and layout for both paths: two meshes need not be numbered alike (run after
    # test_accuracy's 2-rank test, two meshes made here gave residuals O(1) apart while
    # either path alone agreed with a fresh process: the comparison, not the kernels)
    lay = FieldLayout(meshes.interval(MPI.COMM_WORLD, 9, -50.0, 50.0), [Field("u", 1, 2), Field("p", 1, 2)])
    for line in (True, False):
        Assembler.line_kernels = line
        try:
            prob = Problem(lay, _strip_terms())
        finally:
            Assembler.line_kernels = True
        X = prob.create_global()
        lo, hi = X.getOwnershipRange()
        X.setArray(0.05 * np.sin(np.arange(lo, hi) * 1.3))        # the same numbers on both paths
        Xd = X.copy()
        F = X.duplicate()
        prob.assemble_residual(1.0, X, Xd, F)
        prob.assemble_jacobian(1.0, X, Xd, 3.0, prob.J)
        out.append((F.copy(), prob.J.copy()))
    (F1, J1), (F0, J0) = out
    F1.axpy(-1.0, F0)
    J1.axpy(-1.0, J0)
    assert F1.norm(PETSc.NormType.INFINITY) <= 1e-13 * F0.norm(PETSc.NormType.INFINITY)
    assert J1.norm(PETSc.NormType.INFINITY) <= 1e-13 * J0.norm(PETSc.NormType.INFINITY)
