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
