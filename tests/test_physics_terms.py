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
