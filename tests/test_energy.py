"""Materials from their energy alone (cellmig.materials.energy): P and A by AD against
hand-written laws and closed forms, through every reduction; internal variables and dt = 0."""
import numpy as np
import pytest

from cellmig.core.registry import Param
from cellmig.materials import energy
from cellmig.materials.energy import EnergyLaw, tm
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Membrane, Solid, Strip

I3 = np.eye(3)


class NeoHookeanC(EnergyLaw):
    params = (Param("mu", "kPa", 2.5),)

    def psi(self, C, iv):
        return self.mu / 2 * (tm.trace(C) - 3)


class NeoHookeanF(EnergyLaw):
    variable = "F"
    params = (Param("mu", "kPa", 2.5),)

    def psi(self, F, iv):
        return self.mu / 2 * (tm.trace(F.T @ F) - 3)


class Compressible(EnergyLaw):
    """Ψ = μ/2 (I1 − 3) − μ ln J + λ/2 (ln J)²: a Hessian that varies with C (unlike the above)."""
    params = (Param("mu", "kPa", 2.5), Param("lam", "kPa", 4.0))

    def psi(self, C, iv):
        lnJ = tm.log(tm.linalg.det(C)) / 2
        return self.mu / 2 * (tm.trace(C) - 3) - self.mu * lnJ + self.lam / 2 * lnJ ** 2


def compressible_closed_form(F, mu=2.5, lam=4.0):
    J = np.linalg.det(F)
    FiT = np.swapaxes(np.linalg.inv(F), -1, -2)
    lnJ = np.log(J)[:, None, None]
    P = mu * F + (lam * lnJ - mu) * FiT
    A = (mu * np.einsum("ik,JL->iJkL", I3, I3)[None]
         + lam * np.einsum("niJ,nkL->niJkL", FiT, FiT)
         - (lam * lnJ - mu)[..., None, None] * np.einsum("niL,nkJ->niJkL", FiT, FiT))
    return P, A


class Relaxing(EnergyLaw):
    """Ψ = μ/2 (tr C − 3) + k/2 (tr C − 3 − q)² with q̇ = (tr C − 3 − q)/τ (backward Euler):
    a scalar internal variable whose update depends on C."""
    params = (Param("mu", "kPa", 2.5), Param("k", "kPa", 1.5), Param("tau", "s", 100.0))
    internal_variables = {"q": ()}

    def evolve(self, C, iv, dt):
        a = dt / self.tau
        return {"q": (iv["q"] + a * (tm.trace(C) - 3)) / (1 + a)}

    def psi(self, C, iv):
        return self.mu / 2 * (tm.trace(C) - 3) + self.k / 2 * (tm.trace(C) - 3 - iv["q"]) ** 2


def relaxing_closed_form(F, q_old, dt, mu=2.5, k=1.5, tau=100.0):
    """P = [μ + 2k (tr C − 3 − q₁)] F, q₁ = (q₀ + a(tr C − 3))/(1 + a), and
    A = (μ + 2k e) δ_ik δ_JL + 4k (1 − c) F_iJ F_kL, e = tr C − 3 − q₁, c = a/(1 + a)."""
    a = dt / tau
    c = a / (1 + a)
    t = np.einsum("nij,nij->n", F, F) - 3
    q1 = (q_old + a * t) / (1 + a)
    e = t - q1
    P = (mu + 2 * k * e)[:, None, None] * F
    A = ((mu + 2 * k * e)[:, None, None, None, None] * np.einsum("ik,JL->iJkL", I3, I3)[None]
         + 4 * k * (1 - c) * np.einsum("niJ,nkL->niJkL", F, F))
    return P, A, q1


def random_F(rng, n, spread):
    F = I3 + spread * rng.standard_normal((n, 3, 3))
    F[np.linalg.det(F) < 0.3] = I3 + 0.1 * spread * np.diag([1.0, -1.0, 0.5])
    return F


def rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max()


@pytest.mark.parametrize("spread", [0.01, 0.4])          # near the identity and far from it
def test_neo_hookean_from_its_energy_is_the_hand_written_law(spread):
    rng = np.random.default_rng(1)
    F = random_F(rng, 500, spread)
    ref = NeoHookean(2.5).evaluate(F, True)
    for law in (NeoHookeanC(mu=2.5), NeoHookeanF(mu=2.5)):
        r = law.evaluate(F, True)
        assert rel(r.P, ref.P) < 1e-12 and rel(r.A, ref.A) < 1e-12
        assert rel(law.evaluate(F, False).P, ref.P) < 1e-12
        assert rel(law.energy(F), NeoHookean(2.5).energy(F)) < 1e-12


@pytest.mark.parametrize("spread", [0.01, 0.4])
def test_a_hessian_that_varies_with_C_is_pushed_forward_exactly(spread):
    """The 6 × 6 Hessian in C (and the 9 × 9 one of the F route) against the closed form."""
    rng = np.random.default_rng(2)
    F = random_F(rng, 300, spread)
    P, A = compressible_closed_form(F)
    r = Compressible(mu=2.5, lam=4.0).evaluate(F, True)
    assert rel(r.P, P) < 1e-12 and rel(r.A, A) < 1e-12

    class CompressibleF(EnergyLaw):
        variable = "F"
        params = Compressible.params

        def psi(self, F, iv):
            lnJ = tm.log(tm.linalg.det(F))
            return self.mu / 2 * (tm.trace(F.T @ F) - 3) - self.mu * lnJ + self.lam / 2 * lnJ ** 2
    r = CompressibleF(mu=2.5, lam=4.0).evaluate(F, True)
    assert rel(r.P, P) < 1e-12 and rel(r.A, A) < 1e-12


def test_internal_variables_consistent_tangent_and_the_committed_state():
    """dt > 0: the update's derivative is in A (the consistent tangent); dt = 0: the
    variables do not evolve (evolve is not called) and A is the frozen-state one."""
    rng = np.random.default_rng(3)
    F = random_F(rng, 400, 0.3)
    q0 = 0.1 * rng.standard_normal(400)
    law = Relaxing(mu=2.5, k=1.5, tau=100.0)
    for dt in (0.0, 30.0, 1e4):
        r = law.evaluate(F, True, {"q": q0}, dt)
        P, A, q1 = relaxing_closed_form(F, q0, dt)
        assert rel(r.P, P) < 1e-12 and rel(r.A, A) < 1e-12
        assert np.abs(r.new_internal["q"] - q1).max() < 1e-14
    assert np.array_equal(law.evaluate(F, False, {"q": q0}, 0.0).new_internal["q"], q0)
    r = law.evaluate(F, True, None, 30.0)                    # no internal variables yet: the variables start at 0
    assert rel(r.P, relaxing_closed_form(F, 0.0 * q0, 30.0)[0]) < 1e-12


def test_chunks_structural_zeros_and_empty_batches(monkeypatch):
    rng = np.random.default_rng(4)
    F = random_F(rng, 50, 0.3)
    q0 = 0.1 * rng.standard_normal(50)
    law = Relaxing()
    whole = law.evaluate(F, True, {"q": q0}, 30.0)
    law.chunk = 7                                            # 8 chunks, the last one short
    parts = law.evaluate(F, True, {"q": q0}, 30.0)
    assert np.array_equal(whole.P, parts.P) and np.array_equal(whole.A, parts.A)
    assert np.array_equal(whole.new_internal["q"], parts.new_internal["q"])
    monkeypatch.setattr(energy, "ZERO", None)                # dense zeros instead: same numbers
    dense = Relaxing().evaluate(F, True, {"q": q0}, 30.0)
    assert rel(dense.A, whole.A) < 1e-15 and rel(dense.P, whole.P) < 1e-15
    e = Relaxing().evaluate(np.zeros((0, 3, 3)), True, {"q": np.zeros(0)}, 30.0)
    assert e.P.shape == (0, 3, 3) and e.A.shape == (0, 3, 3, 3, 3) and e.new_internal["q"].shape == (0,)


@pytest.mark.parametrize("red", [Strip(), Membrane()])
def test_every_reduction_gets_the_same_reduced_response(red):
    rng = np.random.default_rng(5)
    d = red.dim
    Fr = np.eye(d) + 0.2 * rng.standard_normal((3, 4, d, d))
    P0, A0, _ = red.response(NeoHookean(2.5), Fr, True)
    P1, A1, _ = red.response(NeoHookeanC(mu=2.5), Fr, True)
    assert rel(P1, P0) < 1e-12 and rel(A1, A0) < 1e-12
    P2, _, _ = red.response(Compressible(), Fr, False)
    assert P2.shape == Fr.shape
    F3 = rng.standard_normal((3, 4, 3, 3)) * 0.1 + I3
    s0 = Solid().cauchy(NeoHookean(2.5), F3, np.ones((3, 4)))
    s1 = Solid().cauchy(NeoHookeanC(mu=2.5), F3, np.ones((3, 4)))
    assert rel(s1, s0) < 1e-12


def test_parameters_and_errors():
    law = NeoHookeanC()
    assert law.mu == 2.5 and NeoHookeanC(mu=3).mu == 3.0
    with pytest.raises(TypeError, match="unknown parameters"):
        NeoHookeanC(nu=0.3)

    class Numeric(EnergyLaw):
        def psi(self, C, iv):
            return 1.0
    with pytest.raises(TypeError, match="tensortrax tensor"):
        Numeric().evaluate(np.array([I3]), False)
