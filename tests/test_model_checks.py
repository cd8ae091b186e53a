"""MODEL.md's checks with known answers (1–5) and the paper's claims on its scenes."""
import os

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from cellmig.config import load_config
from cellmig.core import mesh as meshes
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.problem import Problem
from cellmig.core.timestepping import TimeIntegrator, TimeSettings
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Membrane, Solid, Strip
from cellmig.physics.terms import Friction, Momentum, Propulsion
from cellmig.physics.traction_laws import LinearStiffness
from cellmig.physics.substrates import Uniform
from cellmig.model.simulation import Simulation

CONFIGS = os.path.join(os.path.dirname(__file__), "..", "configs")
L, KAPPA = 250.0, 0.3


def cfg(path=None, **sets):
    return load_config(path, [f"{k}={v}" for k, v in sets.items()])[0]


def set_global(problem, X, U):
    lv = problem.dm.createLocalVec()
    lv.setArray(U)
    problem.dm.localToGlobal(lv, X, addv=PETSc.InsertMode.INSERT)
    lv.destroy()


# -- check 1: polarisation alone on a fixed interval ------------------------------------------

def _p_only(gamma="0 um/(MPa*s)", substrate="uniform"):
    sets = {"model.mechanics": "false", "domain.cells": 200, "discretisation.degree": 2,
            "model.flow_rule.gamma": f'"{gamma}"', "time.method": "bdf", "time.dt": '"20 s"', "time.end": '"8 h"'}
    c = cfg(**sets)
    if substrate == "linear":
        c["model"]["substrate"] = {"type": "linear", "E0": 20.0, "gradient": 0.0575, "x0": 0.0, "axis": 0}
    return Simulation(c, None)


def test_polarisation_series_solution():
    sim = _p_only()
    sim.run()
    x, p = sim.layout.owned_node_values("p", sim.local_solution())
    x = x[:, 0]
    n = np.arange(1, 4000)[:, None]
    series = x / L + (2 * (-1.0) ** n / (n * np.pi) * np.sin(n * np.pi * x / L)
                      * np.exp(-KAPPA * (n * np.pi / L) ** 2 * sim.t)).sum(axis=0)
    assert np.abs(p[:, 0] - series).max() <= 1e-4


def test_polarisation_steady_state_with_durotaxis():
    sim = _p_only(gamma="0.01 um/(MPa*s)", substrate="linear")
    X = sim.problem.solve_steady()
    x, p = sim.layout.owned_node_values("p", sim.problem.local_solution(X, 0.0))
    x = x[:, 0]
    g = 1e-5 * 0.0575
    exact = x / L + g * (L ** 2 - x ** 2) / (2 * KAPPA)
    assert np.abs(p[:, 0] - exact).max() <= 1e-4
    assert g * L ** 2 / (2 * KAPPA) > 0.05          # the durotactic part is not negligible


def _p_rectangle(nx, ny, degree, symmetry="[]"):
    """Check 1 on a rectangle: p = ±e_x on left/right, the gradient of E_s along y, top and
    bottom free (zero flux) — or symmetry planes."""
    c = cfg(**{"model.mechanics": "false", "domain.type": "rectangle", "domain.length": '"500 um"',
               "domain.width": '"100 um"', "domain.cells": f"[{nx},{ny}]", "discretisation.degree": degree,
               "domain.leading_edges": "[left,right]", "domain.symmetry": symmetry,
               "model.flow_rule.gamma": '"0.01 um/(MPa*s)"'})
    c["model"]["substrate"] = {"type": "linear", "E0": 20.0, "gradient": 0.0575, "x0": 0.0, "axis": 1}
    sim = Simulation(c, None)
    X = sim.problem.solve_steady()
    x, p = sim.layout.owned_node_values("p", sim.problem.local_solution(X, 0.0))
    g = 1e-5 * 0.0575
    # p_x = x/L; p_y is check 1's durotactic part, g (L² − x²)/(2κ), whatever y (zero flux on top/bottom)
    exact = np.column_stack([x[:, 0] / L, g * (L ** 2 - x[:, 0] ** 2) / (2 * KAPPA)])
    err = MPI.COMM_WORLD.allreduce(float(np.abs(p - exact).max()) if len(p) else 0.0, op=MPI.MAX)
    return err, g * L ** 2 / (2 * KAPPA)


def test_durotaxis_on_free_boundaries_has_zero_flux():
    """The durotactic term's boundary integral on free sides: without it the natural
    condition there is κ ∂p/∂n = −γ E_s n, and p_y is off by 0.095 (more than its size,
    0.060) on every mesh. With it: P2 holds the exact (quadratic) solution to round-off, P1
    converges at h² (9.4e-6 → 2.3e-6 from 50×10 to 100×20 cells)."""
    e2, size = _p_rectangle(25, 5, 2)
    assert size > 0.05 and e2 <= 1e-10
    e_coarse, _ = _p_rectangle(50, 10, 1)
    e_fine, _ = _p_rectangle(100, 20, 1)
    assert e_fine <= 5e-6 and 3.5 <= e_coarse / e_fine <= 4.5      # second order, nothing left over


@pytest.mark.mpi
def test_durotaxis_on_free_boundaries_on_two_ranks():
    e2, _ = _p_rectangle(25, 5, 2)          # the free faces of each rank, none at the cut
    assert e2 <= 1e-10


# -- check 2: small strain with p held at x/L -----------------------------------------------------

def test_small_strain_tension_and_edge_displacement():
    comm = MPI.COMM_WORLD
    mesh = meshes.interval(comm, 200, -L, L, cell_regions={"all": np.arange(200)})
    lay = FieldLayout(mesh, [Field("u", 1, 2), Field("p", 1, 2)],
                      [DirichletBC("p", "all", lambda x, t: x[:, 0] / L)])
    f, mu, h0 = 1e-4, 2.5, 6.0                       # small f: strains ~ 1e-4
    red = Strip()
    law = LinearStiffness(zeta=1.0, f_ref=f, xi=0.0, E_ref=8.0)
    prob = Problem(lay, [Momentum(red, NeoHookean(mu), h0), Friction(red, 1.0), Propulsion(red, law, Uniform(E=1.0))])
    X = prob.create_global()
    TimeIntegrator(prob, TimeSettings(t_end=4e4, dt=200.0, method="bdf")).run(X)
    U = prob.local_solution(X, 4e4)
    E1 = 4 * mu * h0
    x, u = lay.owned_node_values("u", U)
    u_edge = np.interp(L, x[:, 0], u[:, 0]) - np.interp(0.0, x[:, 0], u[:, 0])
    assert abs(u_edge / (f * L ** 2 / (3 * E1)) - 1) <= 5e-3
    s = prob.assembler.state(0.0, U, None)
    lam = 1 + s.grads["u"][..., 0, 0]
    N = mu * h0 * (lam - lam ** -3)
    Xq = s.X[..., 0]
    N_exact = f * (L ** 2 - Xq ** 2) / (2 * L)
    assert np.abs(N - N_exact).max() <= 5e-3 * N_exact.max()


# -- check 3: homogeneous stretch ----------------------------------------------------------------

@pytest.mark.parametrize("lam", [0.8, 1.0, 1.3, 2.0])
def test_homogeneous_stretch_pointwise(lam):
    mu, h0 = 2.5, 6.0
    F1 = np.full((1, 1, 1, 1), lam)
    P, _, _ = Strip().response(NeoHookean(mu), F1, False)
    assert np.isclose(h0 * P[0, 0, 0, 0], mu * h0 * (lam - lam ** -3))
    F2 = np.array([[[[lam, 0.0], [0.0, 1.0]]]])
    P2, _, _ = Membrane().response(NeoHookean(mu), F2, False)
    assert np.isclose(h0 * P2[0, 0, 0, 0], mu * h0 * (lam - lam ** -3))
    F3 = np.diag([lam, 1.0, 1 / lam])[None, None]
    sig = Solid().cauchy(NeoHookean(mu), F3, np.array([[mu / lam ** 2]]))
    assert np.isclose(sig[0, 0, 2, 2], 0.0, atol=1e-14) and np.isclose(sig[0, 0, 0, 0], mu * (lam ** 2 - lam ** -2))


def test_homogeneous_stretch_of_the_mixed_solid():
    """A slab stretched by λ along x (sliding base, free top): Π = μ/λ² and u_z = (1/λ − 1) z."""
    comm = MPI.COMM_WORLD
    lam, mu = 1.25, 2.5
    mesh = meshes.box(comm, 4, 2, 2, (0, 0, 0), (4.0, 1.0, 1.0))
    bcs = [DirichletBC("u", "left", 0.0, components=[0]), DirichletBC("u", "right", (lam - 1) * 4.0, components=[0]),
           DirichletBC("u", "front", 0.0, components=[1]), DirichletBC("u", "back", 0.0, components=[1]),
           DirichletBC("u", "bottom", 0.0, components=[2])]
    lay = FieldLayout(mesh, [Field("u", 3, 2), Field("Pi", 1, 1)], bcs)
    prob = Problem(lay, [Momentum(Solid(), NeoHookean(mu), 1.0)])
    X = prob.create_global()
    U0 = np.zeros(lay.nlocal)
    idx, xy, _ = lay.field_slices_of_local("Pi")
    U0[idx] = mu
    set_global(prob, X, U0)
    X = prob.solve_steady(X)
    U = prob.local_solution(X, 0.0)
    _, Pi = lay.owned_node_values("Pi", U)
    assert np.abs(Pi - mu / lam ** 2).max() < 1e-9
    xu, u = lay.owned_node_values("u", U)
    assert np.abs(u[:, 2] - (1 / lam - 1) * xu[:, 2]).max() < 1e-9


# -- check 4: the momentum identity at every step -------------------------------------------------

@pytest.mark.parametrize("config", ["gradient_ii_gamma.yaml", "homogeneous.yaml"])
def test_momentum_identity_every_step(config):
    c = cfg(os.path.join(CONFIGS, config), **{"time.end": '"2 h"'})
    sim = Simulation(c, None)
    a = sim.problem.assembler
    prev = {"U": sim.local_solution()}
    worst = []

    def on_step(s, step, t, dt, its):
        U = s.local_solution()
        Ud = (U - prev["U"]) / dt                     # backward Euler's rate
        st = a.state(t, U, Ud)
        lam = 1 + st.grads["u"][..., 0, 0]
        x = st.X + st.values["u"]
        ft = s.parts.traction.value(s.parts.substrate.value(x))
        lhs = (s.parts.traction.zeta * lam * st.rates["u"][..., 0] * a.wdet).sum()
        rhs = (lam * ft * st.values["p"][..., 0] * a.wdet).sum()
        worst.append(abs(lhs - rhs) / max(abs(rhs), (lam * ft * a.wdet).sum()))
        prev["U"] = U

    sim.run(on_step=on_step)
    assert len(worst) == 120
    assert max(worst) < 1e-8


# -- check 5: uniform polarisation translates rigidly -------------------------------------------------

@pytest.mark.parametrize("reduction", ["strip", "membrane"])
def test_uniform_polarisation_rigid_translation(reduction):
    comm = MPI.COMM_WORLD
    p0, f, zeta = 0.6, 0.25, 1.0
    if reduction == "strip":
        mesh, red, d = meshes.interval(comm, 50, -L, L), Strip(), 1
        bcs = [DirichletBC("p", r, p0) for r in ("left", "right")]
    else:
        mesh, red, d = meshes.rectangle(comm, 20, 4, (-L, -20.0), (L, 20.0)), Membrane(), 2
        bcs = [DirichletBC("p", r, p0, components=[0]) for r in ("left", "right", "bottom", "top")]
        bcs += [DirichletBC("p", r, 0.0, components=[1]) for r in ("left", "right", "bottom", "top")]
    lay = FieldLayout(mesh, [Field("u", d, 1), Field("p", d, 1)], bcs)
    from cellmig.physics.flow_rules import DiffusionDurotaxis
    sub = Uniform(E=20.0)
    terms = [Momentum(red, NeoHookean(2.5), 6.0), Friction(red, zeta), Propulsion(red, LinearStiffness(zeta=zeta, f_ref=f), sub)]
    terms += DiffusionDurotaxis(kappa=0.3).terms(sub)
    prob = Problem(lay, terms)
    X = prob.create_global()
    U0 = np.zeros(lay.nlocal)
    idx, _, _ = lay.field_slices_of_local("p")
    U0[idx[:, 0]] = p0
    set_global(prob, X, U0)
    T = 3600.0
    TimeIntegrator(prob, TimeSettings(t_end=T, dt=300.0)).run(X)
    U = prob.local_solution(X, T)
    xu, u = lay.owned_node_values("u", U)
    v = f * p0 / zeta
    assert np.abs(u[:, 0] - v * T).max() < 1e-9 * v * T
    if d == 2:
        assert np.abs(u[:, 1]).max() < 1e-9


# -- the paper's claims ------------------------------------------------------------------------------

def run_scene(name, **sets):
    sim = Simulation(cfg(os.path.join(CONFIGS, name), **sets), None)
    sim.run()
    rows = sim.write_profile()
    return sim.summary(), rows


@pytest.fixture(scope="module")
def scenes():
    return {k: run_scene(f"{k}.yaml") for k in ("homogeneous", "gradient_i", "gradient_ii", "gradient_ii_gamma")}


def test_homogeneous_symmetric_with_free_edges(scenes):
    s, rows = scenes["homogeneous"]
    assert abs(s["disp_left"] + s["disp_right"]) <= 1e-8 * s["disp_right"]
    assert abs(s["x_centroid"]) <= 1e-8 * s["disp_right"]
    sxx = rows[:, 2]
    assert abs(sxx[0]) < 0.01 * sxx.max() and abs(sxx[-1]) < 0.01 * sxx.max()   # σ → 0 at the edges
    i = np.argmax(sxx)
    assert abs(rows[i, 0]) < 5.0                       # maximum inside, at the centre


def test_hypothesis_i_migrates_with_unchanged_stress(scenes):
    h, _ = scenes["homogeneous"]
    s, rows = scenes["gradient_i"]
    assert s["x_centroid"] > 20.0                      # towards the stiff side (+x)
    assert abs(s["sigma_xx_max"] / h["sigma_xx_max"] - 1) < 0.05


def documented_scenes():
    """docs/model.md's table 'What the scenes show': scene -> (centroid shift μm, σ_xx,max kPa,
    change %, peak x μm), read from the doc itself so that the two cannot drift apart."""
    import re
    text = open(os.path.join(os.path.dirname(__file__), "..", "docs", "model.md"), encoding="utf-8").read()
    table = text.split("## What the scenes show", 1)[1].split("\n\n", 2)[1]
    rows = [r.strip("|").split("|") for r in table.splitlines() if r.startswith("|")][2:]
    num = lambda s: 0.0 if s.strip() in ("0", "—", "centre") else float(re.sub(r"[^0-9.+-]", "", s))
    names = ["homogeneous", "gradient_i", "gradient_ii", "gradient_ii_gamma"]
    assert len(rows) == len(names)
    return {n: tuple(num(c) for c in r[1:]) for n, r in zip(names, rows)}


def test_the_documented_numbers(scenes):
    """Each number of docs/model.md's scene table, at tolerances that a 10 % error in γ or ξ
    breaks (measured once by perturbing them: γ + 10 % moves the centroid of (i) by +4.9 μm and
    its peak by +5 μm; ξ + 10 % moves (ii)'s centroid by +11.8 μm, σmax by +0.31 kPa, the peak by
    +20 μm; γ + 10 % in (ii, γ) moves its centroid by +5.4 μm and σmax by +0.024 kPa)."""
    h = scenes["homogeneous"][0]["sigma_xx_max"]
    for name, (shift, smax, change, peak) in documented_scenes().items():
        s, rows = scenes[name]
        x_peak = rows[np.argmax(rows[:, 2]), 0]
        assert abs(s["x_centroid"] - shift) <= 0.005 * abs(shift) + 0.06, (name, s["x_centroid"], shift)
        assert abs(s["sigma_xx_max"] - smax) <= 0.001 * smax, (name, s["sigma_xx_max"], smax)
        assert abs(100 * (s["sigma_xx_max"] / h - 1) - change) <= 0.1, (name, s["sigma_xx_max"] / h, change)
        assert abs(x_peak - peak) <= 3.0, (name, x_peak, peak)   # the profile's spacing is ~3.5 μm


@pytest.mark.parametrize("variant", ["gradient_ii", "gradient_ii_gamma"])
def test_hypothesis_ii_migrates_with_raised_skewed_stress(scenes, variant):
    h, _ = scenes["homogeneous"]
    s, rows = scenes[variant]
    assert s["x_centroid"] > 20.0
    assert s["sigma_xx_max"] / h["sigma_xx_max"] - 1 > 0.10
    x_peak = rows[np.argmax(rows[:, 2]), 0]
    assert x_peak > s["x_centroid"]                    # peak on the stiff side of the centroid
