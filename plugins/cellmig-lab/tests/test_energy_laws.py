"""Laws written as energies (cellmig.materials.energy): the Ψ twins of the hand-written laws
agree with them and pass the checker; the active-tension law against its closed forms."""
import numpy as np
import pytest
from mpi4py import MPI

import cellmig_lab.psi_twins  # noqa: F401  (registers neo_hookean_psi, maxwell_psi)
from cellmig.model.checking import assert_type_tangents
from cellmig.core.termcheck import check_term, random_state
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Membrane, Solid, Strip
from cellmig.physics.terms import Momentum
from cellmig_lab.active import ActiveTension
from cellmig_lab.maxwell import MaxwellNeoHookean
from cellmig_lab.psi_twins import MaxwellPsi, NeoHookeanPsi

I3 = np.eye(3)


def rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max()


def random_F(rng, n, spread):
    F = I3 + spread * rng.standard_normal((n, 3, 3))
    F[np.linalg.det(F) < 0.3] = I3
    return F


@pytest.mark.parametrize("spread", [0.01, 0.4])
def test_twins_are_the_hand_written_laws(spread):
    """P, A and the updated metric to round-off: near the identity and far from it, with a
    committed viscous metric, for a zero step, a short one and one of 100 τ."""
    rng = np.random.default_rng(7)
    F = random_F(rng, 400, spread)
    h = 0.1 * rng.standard_normal((400, 3, 3))
    internal = {"visc_A": 0.5 * (h + np.swapaxes(h, 1, 2))}
    for dt in (0.0, 30.0, 1e4):
        a = MaxwellPsi(mu=2.5, mu_v=4.0, tau=100.0).evaluate(F, True, internal, dt)
        b = MaxwellNeoHookean(2.5, 4.0, 100.0).evaluate(F, True, internal, dt)
        assert rel(a.P, b.P) < 1e-12 and rel(a.A, b.A) < 1e-12
        assert np.abs(a.new_internal["visc_A"] - b.new_internal["visc_A"]).max() < 1e-14
    a, b = NeoHookeanPsi(mu=2.5).evaluate(F, True), NeoHookean(2.5).evaluate(F, True)
    assert rel(a.P, b.P) < 1e-12 and rel(a.A, b.A) < 1e-12


@pytest.mark.parametrize("name", ["neo_hookean_psi", "maxwell_psi"])
def test_twins_pass_the_checker(name):
    assert assert_type_tangents(name).count("ok") >= 21          # 7 terms × 3 reductions


def test_a_tangent_without_the_update_fails_the_checker():
    """What the energy route gets right: an update held fixed in the tangent (a constant
    tensor built from its values) misses dA/dC, and the checker says so at Δt ~ τ."""
    import tensortrax as tr

    class Detached(MaxwellPsi):
        def evolve(self, C, iv, dt):
            new = super().evolve(C, iv, dt)["visc_A"]
            return {"visc_A": tr.Tensor(x=tr.f(new), ntrax=new.ntrax)}

    rng = np.random.default_rng(0)
    s = random_state({"u": 1}, 1, rng)
    s.dt = 1800.0
    s.internal["visc_A"] = np.zeros(s.shape + (3, 3))
    bad = [r for r in check_term(Momentum(Strip(), Detached(mu=2.5, mu_v=2.5, tau=3600.0), 6.0), s) if not r.ok]
    assert bad, "the checker did not see the missing update derivative"
    ok = check_term(Momentum(Strip(), MaxwellPsi(mu=2.5, mu_v=2.5, tau=3600.0), 6.0), s)
    assert all(r.ok for r in ok)


LAMBDAS = np.array([0.6, 0.97, 1.0, 1.3, 2.0])


def test_active_tension_homogeneous_stretch_closed_forms():
    """Strip F = diag(λ, 1, 1/λ): P_r = μ(λ − λ⁻³) + T_a, A_r = μ(1 + 3λ⁻⁴), σ_xx = P_r λ
    (the solid gives the same σ_xx with Π = μλ⁻²); membrane F₂ = λI: P_r = (μ(λ − λ⁻⁵) + T_a λ) I."""
    mu, Ta = 2.5, 0.3
    law = ActiveTension(mu=mu, T_a=Ta)
    lam = LAMBDAS[:, None, None]
    P, A, _ = Strip().response(law, lam, True)
    assert np.abs(P[:, 0, 0] - (mu * (LAMBDAS - LAMBDAS ** -3) + Ta)).max() < 1e-12
    assert np.abs(A[:, 0, 0, 0, 0] - mu * (1 + 3 * LAMBDAS ** -4)).max() < 1e-12
    assert np.abs(Strip().cauchy(law, lam)[:, 0, 0] - (mu * (LAMBDAS ** 2 - LAMBDAS ** -2) + Ta * LAMBDAS)).max() < 1e-12
    F = np.zeros((len(LAMBDAS), 3, 3))
    F[:, 0, 0], F[:, 1, 1], F[:, 2, 2] = LAMBDAS, 1.0, 1.0 / LAMBDAS
    sig = Solid().cauchy(law, F, mu * LAMBDAS ** -2)
    assert np.abs(sig[:, 0, 0] - (mu * (LAMBDAS ** 2 - LAMBDAS ** -2) + Ta * LAMBDAS)).max() < 1e-12
    assert np.abs(sig[:, 2, 2]).max() < 1e-12                       # the free top face
    P2, _, _ = Membrane().response(law, LAMBDAS[:, None, None] * np.eye(2), False)
    expected = mu * (LAMBDAS - LAMBDAS ** -5) + Ta * LAMBDAS
    assert np.abs(P2 - expected[:, None, None] * np.eye(2)).max() < 1e-12
    # T_a = 0 is the neo-Hookean law
    assert rel(ActiveTension(mu=mu, T_a=0.0).evaluate(F, True).A, NeoHookean(mu).evaluate(F, True).A) < 1e-12


def test_a_free_active_strip_contracts_to_its_closed_form():
    """Without traction, a strip on friction alone relaxes to N = 0: the homogeneous
    contraction u = (λ* − 1) X with μ(λ* − λ*⁻³) = −T_a, through the FE machinery."""
    from scipy.optimize import brentq

    from cellmig.core import mesh as meshes
    from cellmig.core.fields import Field, FieldLayout
    from cellmig.core.problem import Problem
    from cellmig.core.timestepping import TimeIntegrator, TimeSettings
    from cellmig.physics.terms import Friction
    mu, Ta = 2.5, 0.3
    lam = brentq(lambda x: mu * (x - x ** -3) + Ta, 0.5, 1.0)
    mesh = meshes.interval(MPI.COMM_WORLD, 20, -100.0, 100.0)
    lay = FieldLayout(mesh, [Field("u", 1, 1)])
    red = Strip()
    prob = Problem(lay, [Momentum(red, ActiveTension(mu=mu, T_a=Ta), 6.0), Friction(red, 1.0)])
    X = prob.create_global()
    TimeIntegrator(prob, TimeSettings(t_end=3000.0, dt=150.0)).run(X)   # slowest mode: τ = ζL²/(π² h0 4μ) ≈ 70 s
    x, u = lay.owned_node_values("u", prob.local_solution(X, 3000.0))
    assert np.abs(u[:, 0] - (lam - 1.0) * x[:, 0]).max() < 1e-8 * 100.0 * (1 - lam)


def test_a_run_with_the_maxwell_twin_is_the_hand_written_run():
    """The strip scene of configs/maxwell_strip.yaml for 20 min with either law: the same
    summary to round-off (Newton sees the same residuals and tangents)."""
    import os

    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = {}
    for law in ("maxwell_neo_hookean", "maxwell_psi"):
        cfg, _ = load_config(os.path.join(here, "configs", "maxwell_strip.yaml"),
                             ["time.end=20 min", f"model.material.type={law}", "output.fields=false",
                              "output.figures=false"])
        sim = Simulation(cfg, None)
        sim.run()
        out[law] = sim.summary()
        sim.destroy()
    a, b = out["maxwell_neo_hookean"], out["maxwell_psi"]
    for k in ("x_max", "x_min", "sigma_xx_max"):
        assert abs(a[k] - b[k]) <= 1e-12 * max(abs(a[k]), 1.0), (k, a[k], b[k])
