"""The term checker: every term the core ships passes; a wrong tangent is caught and named."""
import numpy as np
import pytest

from cellmig.core.library import LinearReaction, NonlinearDiffusion, Rate, SquaredNorm, Source
from cellmig.core.termcheck import assert_term, check_term, random_state


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("term", [
    NonlinearDiffusion("c", 1.0, 0.5), NonlinearDiffusion("v", 2.0, 0.3), Rate("v", 2.0),
    LinearReaction("c", "v", 0.7), SquaredNorm("c", "v", 0.3),
    Source("c", lambda X, t: np.sin(X[..., 0]) * t),
], ids=lambda t: type(t).__name__)
def test_core_terms_pass(term, dim):
    s = random_state({"c": 1, "v": dim}, dim, np.random.default_rng(dim))
    reports = assert_term(term, s)
    if not isinstance(term, Source):
        assert reports, "the checker compared nothing"


class WrongDiffusion(NonlinearDiffusion):
    """Forgets the ∂k/∂u part of the tangent."""

    def evaluate(self, s, jacobian):
        out = super().evaluate(s, jacobian)
        if jacobian:
            out.g[(self.field, self.field)].pop("g2", None)
        return out


def test_checker_names_the_wrong_block():
    s = random_state({"c": 1}, 2, np.random.default_rng(0))
    bad = [r for r in check_term(WrongDiffusion("c", 1.0, 0.5), s) if not r.ok]
    assert [(r.block, r.test, r.trial) for r in bad] == [("g2", "c", "c")]
    assert bad[0].error > 1e-3
    with pytest.raises(AssertionError, match=r"g2\[c,c\]"):
        assert_term(WrongDiffusion("c", 1.0, 0.5), s)


def test_a_small_block_is_checked_to_rtol_not_to_an_absolute_floor():
    """The durotactic g2 block at γ = 1e-5 is ~7e-7: an absolute floor of 1e-8 let a 1 %
    error pass. The noise allowance is relative to the term's own size now."""
    from cellmig.physics.substrates import Linear
    from cellmig.physics.terms import Durotaxis

    class OnePercentOff(Durotaxis):
        def evaluate(self, s, jacobian):
            out = super().evaluate(s, jacobian)
            if jacobian:
                out.g[("p", "u")]["g2"] = 1.01 * out.g[("p", "u")]["g2"]
            return out

    s = random_state({"u": 2, "p": 2}, 2, np.random.default_rng(0), X_scale=100.0)
    sub = Linear(E0=20.0, gradient=0.0575)
    good = {r.block: r for r in assert_term(Durotaxis(1e-5, sub), s, rtol=1e-5)}
    assert good["g2"].scale < 1e-6 and good["g2"].error / good["g2"].scale < 1e-6
    bad = [r for r in check_term(OnePercentOff(1e-5, sub), s, rtol=1e-5) if not r.ok]
    assert [(r.block, r.test, r.trial) for r in bad] == [("g2", "p", "u")]


class Misdeclared(NonlinearDiffusion):
    """Reads v but declares only c: its (c, v) block would be dropped from the Jacobian."""

    def evaluate(self, s, jacobian):
        out = super().evaluate(s, jacobian)
        out.add("f0", self.field, s.values["v"][..., :1])
        if jacobian:
            out.add_g(self.field, "v", "g0", np.ones(s.shape + (1, 1)))
        return out


def test_a_block_of_an_undeclared_coupling_is_an_error():
    from cellmig.core.terms import UndeclaredCoupling
    s = random_state({"c": 1, "v": 1}, 2, np.random.default_rng(0))
    with pytest.raises(UndeclaredCoupling, match=r"term Misdeclared returned a g0 block for the coupling \(c, v\)"):
        check_term(Misdeclared("c", 1.0, 0.5), s)


def test_the_assembler_refuses_an_undeclared_block():
    from cellmig.core import mesh as meshes
    from cellmig.core.fields import Field, FieldLayout
    from cellmig.core.problem import Problem
    from cellmig.core.terms import UndeclaredCoupling
    from mpi4py import MPI
    lay = FieldLayout(meshes.rectangle(MPI.COMM_SELF, 2, 2), [Field("c", 1, 1), Field("v", 1, 1)], [])
    prob = Problem(lay, [Misdeclared("c", 1.0, 0.5), Rate("v")])
    X = prob.create_global()
    with pytest.raises(UndeclaredCoupling, match=r"Misdeclared.*\(c, v\).*add 'v' to its trials"):
        prob.assembler.jacobian_values(0.0, prob.local_solution(X, 0.0), None, 1.0)
