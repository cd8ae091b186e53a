"""The fast assembly paths (factored g-blocks, cached constant element matrices, residuals
without tangents, blocks of cells) give the numbers of the plain path."""
import numpy as np
import pytest
from mpi4py import MPI

from cellmig.core import mesh as meshes
from cellmig.core.assembler import Assembler
from cellmig.core.fields import Field, FieldLayout
from cellmig.core.terms import Contribution, Factored, Term
from cellmig.materials.base import MaterialResponse
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Solid
from cellmig.physics.substrates import Linear
from cellmig.physics.tensors import cofactor_derivative, det_inv
from cellmig.physics.terms import Durotaxis, Friction, Momentum, PolarisationDiffusion, PolarisationRate, Propulsion
from cellmig.physics.traction_laws import LinearStiffness


class RandomFactored(Term):
    """f1/f0 do not matter here: the Jacobian of random factored blocks of every kind (some
    constant over the points), with or without `dense=True` (the same blocks as plain arrays)."""
    tests, trials = ("u", "p"), ("u", "p")

    def __init__(self, dense):
        self.dense = dense

    def evaluate(self, s, jacobian):
        nc, nq = s.shape
        rng = np.random.default_rng(3)
        r = lambda *shape: rng.standard_normal((nc, nq) + shape)
        out = Contribution()
        blocks = [("u", "u", Factored("g3").add("outer", r(3, 3), r(3, 3), r()).add("swap", r(3, 3), r(3, 3))
                   .add("kron", np.eye(3), 2.5 * np.eye(3)).add("kron", r(3, 3), r(3, 3), r())),
                  ("u", "p", Factored("g1").add("outer", r(3), r(3, 3)).add("outer", r(3), r(3, 3), r())),
                  ("p", "u", Factored("g2").add("outer", r(3, 3), r(3))),
                  ("p", "p", Factored("g3", rest=r(3, 3)).add("kron", rng.standard_normal((3, 3)), np.diag([1.0, 2, 3])))]
        for a, b, F in blocks:
            out.add_g(a, b, F.block, F.dense(3) if self.dense else F)
        out.add_g("u", "u", "g3", r(3, 3, 3, 3))              # a plugin's plain block on a factored pair
        out.add_g("p", "p", "g0", r(), rate=True)
        return out


def _layout(n=(2, 1, 1)):
    mesh = meshes.box(MPI.COMM_WORLD, *n, (0, 0, 0), (2.0, 1.0, 1.0))
    return FieldLayout(mesh, [Field("u", 3, 2), Field("p", 3, 2), Field("Pi", 1, 1)])


def test_factored_blocks_assemble_to_the_dense_element_matrices():
    lay = _layout()
    U = 0.1 * np.random.default_rng(0).standard_normal(lay.nlocal)
    vf = Assembler(lay, [RandomFactored(False)], quadrature_degree=4).jacobian_values(0.0, U, U, 7.0)
    vd = Assembler(lay, [RandomFactored(True)], quadrature_degree=4).jacobian_values(0.0, U, U, 7.0)
    assert np.abs(vf - vd).max() < 1e-12 * np.abs(vd).max()
    assert np.abs(vd).max() > 1.0


def _slab_terms(mu=2.5):
    red = Solid()
    sub = Linear(E0=20.0, gradient=0.0575)
    law = LinearStiffness(zeta=1.0, f_ref=0.25, xi=0.008, E_ref=8.0)
    return [Momentum(red, NeoHookean(mu), 6.0), Friction(red, 1.0, 6.0, in_plane=2), Propulsion(red, law, sub, 6.0),
            PolarisationRate(measure=red.flow_measure), PolarisationDiffusion(0.3, measure=red.flow_measure),
            Durotaxis(1e-3, sub, measure=red.flow_measure)]


class Plain(Term):
    """A term's blocks as plain dense arrays (what a plugin without a fast path returns)."""

    def __init__(self, term):
        self.term, self.tests, self.trials = term, term.tests, term.trials
        self.internal_variables = getattr(term, "internal_variables", {})

    def couplings(self):
        return self.term.couplings()

    def evaluate(self, s, jacobian):
        c = self.term.evaluate(s, jacobian)
        for store in (c.g, c.gt):
            for pair, blocks in store.items():
                for blk, arr in list(blocks.items()):
                    if isinstance(arr, Factored):
                        blocks[blk] = arr.dense(3)
        return c


def test_the_slab_terms_give_the_plain_jacobian_and_blocks_of_cells_change_nothing():
    lay = _layout((3, 2, 1))
    rng = np.random.default_rng(1)
    U, Ud = 0.01 * rng.standard_normal(lay.nlocal), 0.05 * rng.standard_normal(lay.nlocal)
    fast = Assembler(lay, _slab_terms())
    plain = Assembler(lay, [Plain(t) for t in _slab_terms()])
    vf, vp = fast.jacobian_values(0.0, U, Ud, 3.0), plain.jacobian_values(0.0, U, Ud, 3.0)
    assert np.abs(vf - vp).max() < 1e-13 * np.abs(vp).max()
    assert np.array_equal(fast.jacobian_values(0.0, U, Ud, 3.0), vf)      # the cached μ ∇φ·∇φ: same again
    rf = fast.residual(0.0, U, Ud)
    fast.chunk_cells = 5                                                     # 36 cells in 8 chunks
    assert np.abs(fast.jacobian_values(0.0, U, Ud, 3.0) - vf).max() < 1e-14 * np.abs(vf).max()
    assert np.abs(fast.residual(0.0, U, Ud) - rf).max() < 1e-14 * np.abs(rf).max()


def test_the_constant_element_matrix_is_not_reused_for_another_modulus():
    lay = _layout()
    U = 0.05 * np.random.default_rng(2).standard_normal(lay.nlocal)
    a = Assembler(lay, _slab_terms(2.5)[:1])
    v1 = a.jacobian_values(0.0, U, None, 0.0)
    a.terms[0].mat.mu = 5.0           # a fit changes μ in place: the cache is keyed by the value
    v2 = a.jacobian_values(0.0, U, None, 0.0)
    v2_new = Assembler(lay, _slab_terms(5.0)[:1]).jacobian_values(0.0, U, None, 0.0)
    assert np.abs(v2 - v2_new).max() < 1e-13 * np.abs(v2_new).max()
    assert np.abs(v2 - v1).max() > 0.1 * np.abs(v1).max()


def test_solid_momentum_tangent_is_A_minus_pi_cofactor_derivative():
    rng = np.random.default_rng(4)
    F = np.eye(3) + 0.2 * rng.standard_normal((2, 3, 3, 3))
    Pi = rng.standard_normal((2, 3))
    J, Finv = det_inv(F)

    class S:
        dt, shape = 0.0, (2, 3)
        values = {"Pi": Pi[..., None]}

    c = Solid().momentum(NeoHookean(2.5), S, (F, J, Finv), True, {}, 6.0, "u", "Pi")
    g3 = c.g[("u", "u")]["g3"]
    assert isinstance(g3, Factored)
    ref = NeoHookean(2.5).tangent(F.reshape(-1, 3, 3)).reshape(F.shape + (3, 3)) \
        - Pi[..., None, None, None, None] * cofactor_derivative(J, np.swapaxes(Finv, -1, -2))
    assert np.abs(g3.dense(3) - ref).max() < 1e-13 * np.abs(ref).max()


def test_a_law_without_a_compact_tangent_takes_the_plain_path():
    class Dense(NeoHookean):
        def evaluate(self, F, tangent, internal=None, dt=0.0):
            return MaterialResponse(self.stress(F), self.tangent(F) if tangent else None)

    lay = _layout()
    U = 0.05 * np.random.default_rng(5).standard_normal(lay.nlocal)
    red = Solid()
    v1 = Assembler(lay, [Momentum(red, Dense(2.5), 6.0)]).jacobian_values(0.0, U, None, 0.0)
    v2 = Assembler(lay, [Momentum(red, NeoHookean(2.5), 6.0)]).jacobian_values(0.0, U, None, 0.0)
    assert np.abs(v1 - v2).max() < 1e-13 * np.abs(v2).max()


def test_residuals_do_not_compute_the_contact_derivative(monkeypatch):
    lay = _layout()
    U = 0.05 * np.random.default_rng(6).standard_normal(lay.nlocal)
    a = Assembler(lay, _slab_terms())
    r = a.residual(0.0, U, U)

    def no_tangent(self, F, h0, normal=(0.0, 0.0, 1.0)):
        raise AssertionError("a residual asked for ∂m/∂F")
    monkeypatch.setattr(Solid, "contact", no_tangent)
    assert np.array_equal(a.residual(0.0, U, U), r)
    with pytest.raises(AssertionError, match="∂m/∂F"):
        a.jacobian_values(0.0, U, U, 1.0)
