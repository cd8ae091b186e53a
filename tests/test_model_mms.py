"""Manufactured solutions of the full coupled nonlinear model (u, p and, in 3D, Π).

Exact solutions linear in time, so one backward-Euler step is exact in time and the
error is the spatial one; sources from cellmig.core.manufactured. Rates: L2 O(h^{k+1})
for P_k displacement and polarisation, O(h²) for the P1 pressure of Taylor–Hood.
"""
import numpy as np
import pytest
import sympy as sp
from mpi4py import MPI

from cellmig.core import mesh as meshes
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.manufactured import ManufacturedSource
from cellmig.core.problem import Problem
from cellmig.core.timestepping import TimeIntegrator, TimeSettings
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.flow_rules import DiffusionDurotaxis
from cellmig.physics.reductions import Membrane, Solid, Strip
from cellmig.physics.substrates import Linear
from cellmig.physics.terms import Friction, Momentum, Propulsion
from cellmig.physics.traction_laws import LinearStiffness

MU, H0 = 1.0, 1.0
FACES = {1: ["left", "right"], 2: ["left", "right", "bottom", "top"],
         3: ["left", "right", "front", "back", "bottom", "top"]}


def exact_solution(dim):
    X = sp.symbols("x0:%d" % dim)
    t = sp.Symbol("t")
    if dim < 3:
        u = [0.1 * (sp.sin(1.1 * X[i] + 0.7 * sum(X)) + t * sp.cos(0.9 * sum(X) + i)) for i in range(dim)]
    else:
        w = sp.cos(sp.pi * (1 - X[2]) / 2)         # ∂u/∂z = 0 on the free top z = 1
        u = [0.1 * (sp.sin(1.1 * X[0] + 0.7 * X[1]) + t * sp.cos(0.9 * X[1] + 0.4 * X[0])) * w,
             0.1 * (sp.cos(0.8 * X[0] - 0.6 * X[1]) + t * sp.sin(X[0] + X[1])) * w,
             0.05 * (1 + t) * X[2] ** 2]
    p = [0.5 * sp.sin(1.3 * X[i] + 0.5 * sum(X) + 0.2) + 0.2 * t * sp.cos(sum(X) - i) for i in range(dim)]
    fields = {"u": u, "p": p}
    if dim == 3:
        F = sp.eye(3) + sp.Matrix(3, 3, lambda i, j: sp.diff(u[i], X[j]))
        fields["Pi"] = [MU * F[2, 2] ** 2 / F.det()]   # traction-free top for P = μF − Π cof F
    out = {}
    for name, comps in fields.items():
        vfn = sp.lambdify((X, t), comps, "numpy")
        gfn = sp.lambdify((X, t), [[sp.diff(c, x) for x in X] for c in comps], "numpy")
        rfn = sp.lambdify((X, t), [sp.diff(c, t) for c in comps], "numpy")

        def mk(fn, shape_tail):
            def f(Xa, tt):
                args = [Xa[..., k] for k in range(dim)]
                # the lambdified leaves (arrays at the points, or constants), broadcast together;
                # not through an object array, which would box every point's value
                arr = np.array(np.broadcast_arrays(*[np.asarray(a, float) for a in _leaves(fn(args, tt))]))
                return np.moveaxis(arr.reshape(shape_tail + Xa.shape[:-1]), list(range(len(shape_tail))),
                                   list(range(-len(shape_tail), 0)))
            return f
        k = len(comps)
        out[name] = (mk(vfn, (k,)), mk(gfn, (k, dim)), mk(rfn, (k,)))
    return out


def _leaves(v):
    """The leaves of the nested lists a lambdified matrix returns, in order."""
    if isinstance(v, (list, tuple)):
        for x in v:
            yield from _leaves(x)
    else:
        yield v


def build(dim, n, degree):
    comm = MPI.COMM_WORLD
    if dim == 1:
        mesh = meshes.interval(comm, n, 0.0, 1.0)
    elif dim == 2:
        mesh = meshes.rectangle(comm, n, n)
    else:
        mesh = meshes.box(comm, n, n, n)
    red = {1: Strip(), 2: Membrane(), 3: Solid()}[dim]
    ex = exact_solution(dim)
    fields = [Field("u", dim, degree), Field("p", dim, degree)]
    if dim == 3:
        fields.append(Field("Pi", 1, 1))
    bcs = []
    for face in FACES[dim]:
        for name in ("u", "p"):
            if dim == 3 and name == "u" and face == "top":
                continue
            bcs.append(DirichletBC(name, face, (lambda fn: lambda x, t: fn(x, t))(ex[name][0]),
                                   rate=(lambda fn: lambda x, t: fn(x, t))(ex[name][2])))
    layout = FieldLayout(mesh, fields, bcs)
    sub = Linear(E0=2.0, gradient=0.5)
    law = LinearStiffness(zeta=1.0, f_ref=0.5, xi=0.3, E_ref=1.0)
    terms = [Momentum(red, NeoHookean(MU), H0), Friction(red, 1.0, H0, in_plane=2 if dim == 3 else None),
             Propulsion(red, law, sub, H0)]
    terms += DiffusionDurotaxis(kappa=0.5, gamma=0.2).terms(sub, "u", "p", red.flow_measure if dim == 3 else None)
    src = ManufacturedSource(terms, ex)
    return Problem(layout, terms + [src]), ex


def interpolate(problem, ex, t):
    lay = problem.layout
    X = problem.create_global()
    U = np.zeros(lay.nlocal)
    for f in lay.fields:
        idx, xy, _ = lay.field_slices_of_local(f.name)
        U[idx] = ex[f.name][0](xy, t)
    lv = problem.dm.createLocalVec()
    lv.setArray(U)
    from petsc4py import PETSc
    problem.dm.localToGlobal(lv, X, addv=PETSc.InsertMode.INSERT)
    return X


def errors(dim, n, degree, dt=0.1):
    prob, ex = build(dim, n, degree)
    X = interpolate(prob, ex, 0.0)
    TimeIntegrator(prob, TimeSettings(t_end=dt, dt=dt, snes_rtol=1e-12, snes_atol=1e-13)).run(X)
    U = prob.local_solution(X, dt)
    a = prob.assembler
    s = a.state(dt, U, None)
    out = {}
    for f in prob.layout.fields:
        e = ((s.values[f.name] - ex[f.name][0](s.X, dt)) ** 2).sum(-1)
        out[f.name] = np.sqrt(MPI.COMM_WORLD.allreduce(float((e * a.wdet).sum())))
    return out


# each case's rate is that of its last mesh doubling; the 3D P2 case doubles 3 -> 6: its errors are
# in the asymptotic range from 3 cells on, and 8 cells would be most of this file's time
CASES = {(1, 1): [8, 16, 32], (1, 2): [4, 8, 16], (2, 1): [8, 16, 32], (2, 2): [4, 8, 16], (3, 2): [3, 6]}


@pytest.mark.parametrize("dim,degree", sorted(CASES))
def test_full_model_rates(dim, degree):
    errs = [errors(dim, n, degree) for n in CASES[(dim, degree)]]
    for name in errs[0]:
        e = np.array([x[name] for x in errs])
        rate = np.log2(e[-2] / e[-1])
        expected = (degree + 1) if name != "Pi" else 2
        assert rate >= expected - 0.1, (name, e, rate)


if __name__ == "__main__":
    for (dim, degree), ns in sorted(CASES.items()):
        errs = [errors(dim, n, degree) for n in ns]
        for name in errs[0]:
            e = np.array([x[name] for x in errs])
            print(dim, degree, name, e, np.log2(e[:-1] / e[1:]))
