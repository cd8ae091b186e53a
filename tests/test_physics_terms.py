"""Every registered physics term passes the term checker, on every reduction."""
import numpy as np
import pytest

from cellmig.core.termcheck import assert_term, random_state
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Membrane, Solid, Strip
from cellmig.physics.substrates import ClippedLinear, Formula, Linear, Uniform
from cellmig.physics.terms import (Durotaxis, DurotaxisBoundary, Friction, Momentum, PolarisationDiffusion,
                                   PolarisationRate, Propulsion)
from cellmig.physics.traction_laws import LinearStiffness

RED = {1: Strip(), 2: Membrane(), 3: Solid()}
SUBSTRATES = {"linear": Linear(E0=20.0, gradient=0.0575), "uniform": Uniform(E=20.0),
              "formula": Formula(expression="20 + 0.05*x + 3*sin(y/7)")}


def state(dim, seed=0):
    fields = {"u": dim, "p": dim}
    if dim == 3:
        fields["Pi"] = 1
    s = random_state(fields, dim, np.random.default_rng(seed), X_scale=100.0)
    return s


def terms(dim, sub):
    red = RED[dim]
    law = LinearStiffness(zeta=1.0, f_ref=0.25, xi=0.008, E_ref=8.0)
    return [Momentum(red, NeoHookean(2.5), 6.0), Friction(red, 1.0, 6.0), Propulsion(red, law, sub, 6.0),
            Friction(red, 1.0, 6.0, in_plane=min(dim, 2)),
            PolarisationRate(), PolarisationDiffusion(0.3), Durotaxis(1e-5, sub), DurotaxisBoundary(1e-5, sub)] + (
            [PolarisationRate(measure=red.flow_measure), PolarisationDiffusion(0.3, measure=red.flow_measure),
             Durotaxis(1e-5, sub, measure=red.flow_measure),
             DurotaxisBoundary(1e-5, sub, measure=red.flow_measure)] if dim == 3 else [])


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("sub", sorted(SUBSTRATES))
def test_physics_terms_pass_the_checker(dim, sub):
    s = state(dim)
    for term in terms(dim, SUBSTRATES[sub]):
        reports = assert_term(term, s, rtol=1e-5)
        constant = isinstance(term, (Durotaxis, DurotaxisBoundary)) and sub == "uniform" and dim == 1   # γ E_s: no tangent
        assert reports or constant, type(term).__name__


def test_clipped_substrate_terms_away_from_the_kinks():
    sub = ClippedLinear(E0=20.0, gradient=0.0575, E_min=5.0, E_max=40.0)
    s = state(2, 3)
    for term in terms(2, sub):
        assert_term(term, s, rtol=1e-5)


def test_propulsion_makes_one_number_of_a_constant_law_and_refuses_a_law_that_hides_its_e_s():
    """Where f̃ does not vary (a uniform substrate, or a law that does not read E_s) it is made
    once, from the points, as the law's value there; a law that reads E_s but says it does
    not (depends_on_stiffness False) on a varying substrate fails with that message instead
    of getting one value everywhere."""
    from types import SimpleNamespace

    from cellmig.physics.traction_laws import TractionLaw

    class HidesE(TractionLaw):
        params = ()

        def value(self, E):
            return 0.25 + 0.001 * np.asarray(E)

    X = np.linspace(0.0, 500.0, 12).reshape(4, 3, 1)
    s = SimpleNamespace(X=X, values={"u": np.zeros_like(X)}, dim=1)
    f, df = Propulsion(Strip(), LinearStiffness(f_ref=0.25, xi=0.0), Linear(gradient=0.0575))._ftilde(s)
    assert df is None and np.ndim(f) == 0 and f == 0.25
    f, df = Propulsion(Strip(), HidesE(), Uniform(E=20.0))._ftilde(s)
    assert df is None and f == pytest.approx(0.27, rel=1e-15)
    with pytest.raises(ValueError, match="depends_on_stiffness is False"):
        Propulsion(Strip(), HidesE(), Linear(gradient=0.0575))._ftilde(s)
