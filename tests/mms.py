"""Manufactured solutions for the core's coupled nonlinear test system (sympy-derived).

    ċ − ∇·((1 + k1 c²) ∇c) + β |v|² = s_c          (scalar c)
    v̇ − ∇·∇v + α c v            = s_v          (vector v, dim components)

with Dirichlet data from the exact solution on every boundary.
"""
from __future__ import annotations

import numpy as np
import sympy as sp
from petsc4py import PETSc

from cellmig.core import mesh as meshmod
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.library import LinearReaction, NonlinearDiffusion, Rate, SquaredNorm, Source
from cellmig.core.problem import Problem

K1, ALPHA, BETA = 0.5, 0.7, 0.3
REGIONS = {1: ["left", "right"], 2: ["left", "right", "bottom", "top"],
           3: ["left", "right", "front", "back", "bottom", "top"]}


def exact(dim: int, transient: bool):
    xs = sp.symbols("x0:%d" % dim)
    t = sp.Symbol("t")
    T = (1 + t + t ** 2 / 2 + sp.sin(2 * t) / 3) if transient else 1
    r = sum((k + 1) * x for k, x in enumerate(xs))
    c = 0.5 + 0.4 * T * sp.sin(1.3 * r + 0.2) * sp.exp(-0.3 * xs[0])
    v = [T * (0.3 * sp.cos(1.1 * xs[i] + 0.5 * r) + 0.2 * (i + 1)) for i in range(dim)]
    lap = lambda f, coef=1: sum(sp.diff(coef * sp.diff(f, x), x) for x in xs)
    s_c = sp.diff(c, t) - lap(c, 1 + K1 * c ** 2) + BETA * sum(vi ** 2 for vi in v)
    s_v = [sp.diff(vi, t) - lap(vi) + ALPHA * c * vi for vi in v]
    args = (xs, t)
    fc = sp.lambdify(args, c, "numpy")
    fv = [sp.lambdify(args, vi, "numpy") for vi in v]
    fsc = sp.lambdify(args, s_c, "numpy")
    fsv = [sp.lambdify(args, si, "numpy") for si in s_v]

    def on(fn, X, tt):
        return np.broadcast_to(np.asarray(fn([X[..., k] for k in range(dim)], tt), float), X.shape[:-1])

    c_fn = lambda X, tt: on(fc, X, tt)
    v_fn = lambda X, tt: np.stack([on(f, X, tt) for f in fv], axis=-1)
    sc_fn = lambda X, tt: on(fsc, X, tt)[..., None]
    sv_fn = lambda X, tt: np.stack([on(f, X, tt) for f in fsv], axis=-1)
    return c_fn, v_fn, sc_fn, sv_fn


def build_mesh(comm, dim, n):
    if dim == 1:
        return meshmod.interval(comm, n, 0.0, 1.0)
    if dim == 2:
        return meshmod.rectangle(comm, n, n, (0.0, 0.0), (1.0, 1.0))
    return meshmod.box(comm, n, n, n)


def build(comm, dim: int, n: int, degree: int, transient: bool = False, mesh=None, extra_terms=(),
          free=()):
    """The manufactured problem (Dirichlet data on every boundary region except those in `free`)."""
    mesh = mesh or build_mesh(comm, dim, n)
    c_fn, v_fn, sc_fn, sv_fn = exact(dim, transient)
    fields = [Field("c", 1, degree), Field("v", dim, degree)]
    bcs = []
    for reg in (r for r in REGIONS[dim] if r not in free):
        bcs.append(DirichletBC("c", reg, lambda x, t: c_fn(x, t)))
        bcs.append(DirichletBC("v", reg, lambda x, t: v_fn(x, t)))
    layout = FieldLayout(mesh, fields, bcs)
    terms = [NonlinearDiffusion("c", 1.0, K1), SquaredNorm("c", "v", BETA), Source("c", sc_fn),
             NonlinearDiffusion("v", 1.0, 0.0), LinearReaction("c", "v", ALPHA), Source("v", sv_fn)]
    if transient:
        terms = [Rate("c"), Rate("v")] + terms
    problem = Problem(layout, terms + list(extra_terms), quadrature_degree=2 * degree + 1)
    return problem, (c_fn, v_fn)


def l2_errors(problem, U_local, t, exact_fns):
    """Global L2 errors of c and v, integrated with the assembler's quadrature."""
    c_fn, v_fn = exact_fns
    a = problem.assembler
    s = a.state(t, U_local, None)
    ec = ((s.values["c"][..., 0] - c_fn(s.X, t)) ** 2 * a.wdet).sum()
    ev = (((s.values["v"] - v_fn(s.X, t)) ** 2).sum(-1) * a.wdet).sum()
    comm = problem.mesh.comm
    return np.sqrt(comm.allreduce(ec)), np.sqrt(comm.allreduce(ev))


def initial_vector(problem, t0, exact_fns):
    """Global vector interpolating the exact solution at t0 (nodal)."""
    c_fn, v_fn = exact_fns
    lay = problem.layout
    X = problem.create_global()
    Ul = np.zeros(lay.nlocal)
    for name, fn in (("c", lambda x: c_fn(x, t0)[:, None]), ("v", lambda x: v_fn(x, t0))):
        idx, xy, _ = lay.field_slices_of_local(name)
        Ul[idx] = fn(xy)
    lv = problem.dm.createLocalVec()
    lv.setArray(Ul)
    problem.dm.localToGlobal(lv, X, addv=PETSc.InsertMode.INSERT)
    lv.destroy()
    return X
