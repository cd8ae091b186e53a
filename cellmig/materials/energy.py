"""Materials from their energy alone: write Ψ, get P and A by automatic differentiation.

A law subclasses `EnergyLaw` and writes its strain-energy density (per reference volume,
kPa) as a function of the right Cauchy–Green tensor C = FᵀF with numpy-like operations of
`tensortrax.math` (imported as `tm`: `tm.trace`, `tm.linalg.det`, `tm.linalg.inv`,
`tm.log`, `tm.sqrt`, `@`, indexing `C[0, 1]`, …):

    class MyLaw(EnergyLaw):
        params = (Param("mu", "kPa", 2.5, minimum=0.0, exclusive_minimum=True),)
        def psi(self, C, iv):
            return self.mu / 2 * (tm.trace(C) - 3)

and cellmig derives S = 2 ∂Ψ/∂C, P = F S and the tangent

    A_iJkL = ∂P_iJ/∂F_kL = δ_ik S_JL + 4 F_iI F_kK ∂²Ψ/∂C_IJ∂C_KL

with tensortrax (hyper-dual numbers, vectorised over trailing batch axes). C is symmetric,
so only its 6 upper entries are varied: the Hessian is 6 × 6 per point rather than 9 × 9,
and its push-forward to A is one batched (9×6)(6×6)(6×9) product. A law that is not
naturally written in C sets `variable = "F"` and writes `psi(F, iv)` (9 × 9 Hessian,
slower). Every reduction (strip, membrane, solid) uses such a law unchanged: it calls
`evaluate(F (n, 3, 3), tangent, internal, dt)` like for a hand-written law.

Internal variables ξ (viscoelastic branches, remodelling): declare
`internal_variables = {name: shape}` and write the update of a step as a function of the
same variable, `evolve(C, iv, dt) -> {name: ξ_{n+1}}` (e.g. backward Euler in closed
form), with the committed values in `iv` (zero at the start). Then

    P = ∂Ψ/∂F (F; ξ_{n+1})            at the updated variables held fixed,
    A = dP/dF                         the consistent tangent, through ξ_{n+1}(C):

the update is differentiated in one direction only (its δ-variation is dropped, its
Δ-variation kept), so the second variation of Ψ is exactly the derivative of the stress
at fixed ξ along the update. With dt = 0 `evolve` is not called: the internal variables do
not evolve, which is how outputs get the stress of the committed state (materials/base.py).

Cost: a hand-written law is a few numpy expressions; here every operation also carries
the 6 first and 36 second variations. Structural zeros cut it down: where Ψ is linear in C
(the neo-Hookean spring) the Hessian is never formed and A is δ_ik S_JL alone, and a
stress that does not vary over the batch is broadcast. docs/plugins.md compares both routes
on the 3D slab.

Why tensortrax (FElupe's AD library): pure Python on numpy only (no compiled code, ~0.4 MB
installed), batches on trailing axes like our (cells × points) arrays, hyper-dual numbers
give P and the full Hessian in one forward pass without tracing or compilation, and
float64 by default; its one dependency is numpy, so the risk is small (and the code here
uses its public API, bar the structural zero, which has a dense fallback). jax would also
do (jacfwd(grad) under vmap), but its jaxlib wheel is a compiled ~100 MB dependency, float64
needs `jax_enable_x64` set for the whole process, and it compiles again for every new
batch shape (quadrature rules, ranks, probes); autograd builds a Hessian from one reverse
pass per component and is in maintenance mode.
"""
from __future__ import annotations

import numpy as np

from .base import MaterialLaw, MaterialResponse

try:
    import tensortrax as tr
    import tensortrax.math as tm  # noqa: F401  (re-exported for laws: `from cellmig.materials.energy import tm`)
    from tensortrax.math.special import from_triu_1d
except ImportError:                       # optional dependency: `pip install cellmig[energy]`
    tr = tm = from_triu_1d = None

try:   # a structural zero: absorbs products without computing with arrays of zeros
    from tensortrax._tensor import ZERO
except ImportError:                       # older/newer tensortrax: dense zeros (same result, slower)
    ZERO = None

_IU = np.triu_indices(3)                  # Voigt order of the 6 varied entries of C: 00 01 02 11 12 22


def _voigt_map(F: np.ndarray) -> np.ndarray:
    """M (n, 6, 9) with Σ_a M[a, iJ] v_a = Σ_I F_iI V_IJ for a symmetric V with upper entries v:
    A = 4 Mᵀ H M pushes the 6 × 6 Hessian of Ψ(C) forward to ∂²Ψ/∂F∂F (without δ S)."""
    n = F.shape[0]
    M = np.zeros((n, 6, 3, 3))
    for a, (p, q) in enumerate(zip(*_IU)):
        M[:, a, :, q] += F[:, :, p]
        if p != q:
            M[:, a, :, p] += F[:, :, q]
    return M.reshape(n, 6, 9)


def _batch(a, shape: tuple, n: int) -> np.ndarray:
    """A result of tensortrax as (n, *shape): its leading axes are the tensor's (any of size 1
    broadcast), the trailing ones the dual axes (size 1 by now) and the batch (n, or 1)."""
    a = np.asarray(a)
    a = a.reshape(a.shape[:len(shape)] + (-1,))
    return np.moveaxis(np.broadcast_to(a, shape + (n,)), -1, 0)


class EnergyLaw(MaterialLaw):
    """Base of laws given by their strain energy Ψ(C; ξ) (or Ψ(F; ξ)) alone."""

    variable = "C"          # "C": psi(C, iv), 6 varied entries; "F": psi(F, iv), 9
    chunk = 4096            # points per tensortrax evaluation (cache blocking: docs/plugins.md)

    def __init__(self, **kw):
        """Parameters from `params` (defaults filled in), as attributes of the same names."""
        names = {p.name for p in self.params}
        unknown = set(kw) - names
        if unknown:
            raise TypeError(f"{type(self).__name__} got unknown parameters {sorted(unknown)}")
        for p in self.params:
            v = kw.get(p.name, p.default)
            setattr(self, p.name, float(v) if p.kind == "float" and v is not None else v)

    # --- what a law writes -------------------------------------------------------------
    def psi(self, X, iv: dict):  # pragma: no cover - the one method a law must write
        """Ψ (kPa) at X = C (or F, with variable = "F"); iv: internal variables by name."""
        raise NotImplementedError

    def evolve(self, X, iv: dict, dt: float) -> dict:
        """The internal variables at the end of a step of dt > 0 from the committed `iv`."""
        return iv

    # --- what cellmig calls --------------------------------------------------------------
    def evaluate(self, F, tangent, internal=None, dt=0.0):
        if tr is None:
            raise ImportError(f"{type(self).__name__} is written as an energy and needs tensortrax: "
                              "pip install tensortrax (or cellmig[energy])")
        F = np.asarray(F, dtype=float)
        n = F.shape[0]
        committed = {k: (np.asarray(internal[k], float).reshape((n,) + tuple(s)) if internal and k in internal
                     else np.zeros((n,) + tuple(s))) for k, s in self.internal_variables.items()}
        P = np.empty((n, 3, 3))
        A = np.empty((n, 3, 3, 3, 3)) if tangent else None
        new = {k: np.empty_like(v) for k, v in committed.items()}
        for s in range(0, n, self.chunk):
            sl = slice(s, min(s + self.chunk, n))
            Pc, Ac, Nc, spread = self._evaluate_chunk(F[sl], tangent, {k: v[sl] for k, v in committed.items()}, dt)
            if s == 0 and spread is not None and not committed:
                # derivatives that never met a point's data (Ψ linear in C: the neo-Hookean
                # spring) are the same everywhere: one S (or P) and one A for the whole batch
                return MaterialResponse(spread(F), np.broadcast_to(Ac, (n, 3, 3, 3, 3)) if tangent else None, {})
            P[sl] = Pc
            if tangent:
                A[sl] = Ac
            for k, v in Nc.items():
                new[k][sl] = v
        return MaterialResponse(P, A, new)

    def energy(self, F, internal=None):
        """Ψ at F (n, 3, 3) with the committed internal variables `internal` ({name: (n, *shape)})."""
        F = np.asarray(F, dtype=float)
        n = F.shape[0]
        X = np.einsum("nki,nkj->ijn", F, F) if self.variable == "C" else np.moveaxis(F, 0, -1)
        T = tr.Tensor(x=X, ntrax=1)
        iv = {k: self._constant(np.asarray(internal[k], float) if internal and k in internal
                                else np.zeros((n,) + tuple(s)), T)
              for k, s in self.internal_variables.items()}
        return _batch(tr.f(self.psi(T, iv)), (), n)

    def stress(self, F):
        return self.evaluate(F, False).P

    def tangent(self, F):
        return self.evaluate(F, True).A

    # --- the AD --------------------------------------------------------------------------
    @staticmethod
    def _constant(a: np.ndarray, like):
        """(n, *shape) values as a constant tensor aligned with `like` (its trailing axes)."""
        x = np.moveaxis(a, 0, -1)
        x = x.reshape(x.shape[:-1] + (1,) * (like.ntrax - 1) + x.shape[-1:])
        return tr.Tensor(x=x, δx=ZERO, Δx=ZERO, Δδx=ZERO, ntrax=like.ntrax)

    @staticmethod
    def _frozen(x):
        """ξ_{n+1}(C) varied along Δ only (see the module docstring)."""
        if not isinstance(x, tr.Tensor):
            raise TypeError("evolve must return tensors computed from its arguments (or iv's own)")
        return tr.Tensor(x=tr.f(x), δx=ZERO, Δx=tr.Δ(x), Δδx=ZERO, ntrax=x.ntrax)

    def _evaluate_chunk(self, F, tangent, internal, dt):
        n = F.shape[0]
        sym = self.variable == "C"
        g, h, new_internal = self._variations(F, tangent, internal, dt)
        # batch-constant: the variations kept their trailing axis of 1 (or are structural zeros)
        # (in C, a batch-constant S also needs a vanishing Hessian: 4 Mᵀ H M varies with F)
        constant = n > 1 and all(not isinstance(d, np.ndarray) or d.shape[-1] == 1 for d in (g, h)) \
            and not (sym and isinstance(h, np.ndarray))
        m = 1 if constant else n
        P, S, spread = _stress(F, g, sym, constant, m)
        if not tangent:
            return P, None, new_internal, spread
        return P, _tangent(F, h, S, sym, constant, m), new_internal, spread

    def _variations(self, F, tangent, internal, dt):
        """Ψ's first (and, for a tangent, second) variations at the chunk's F through
        tensortrax, and the internal variables evolved over dt."""
        n = F.shape[0]
        sym = self.variable == "C"
        if sym:
            C = np.einsum("nki,nkj->ijn", F, F)
            T = tr.Tensor(x=C[_IU], ntrax=1)
        elif self.variable == "F":
            T = tr.Tensor(x=np.moveaxis(F, 0, -1), ntrax=1)
        else:
            raise ValueError(f"variable must be 'C' or 'F', not {self.variable!r}")
        T.init(gradient=not tangent, hessian=tangent, sym=sym)
        X = from_triu_1d(T) if sym else T
        iv = {k: self._constant(v, X) for k, v in internal.items()}
        new = iv
        if internal and dt > 0.0:
            new = self.evolve(X, iv, dt)
            missing = set(internal) - set(new)
            if missing:
                raise KeyError(f"{type(self).__name__}.evolve returned no {sorted(missing)}")
        W = self.psi(X, {k: self._frozen(v) for k, v in new.items()})
        if not isinstance(W, tr.Tensor):
            raise TypeError(f"{type(self).__name__}.psi must return a tensortrax tensor of its argument")
        new_internal = {k: _batch(tr.f(v) if isinstance(v, tr.Tensor) else v, tuple(internal[k].shape[1:]), n)
                        for k, v in new.items()}
        return tr.δ(W), (tr.Δδ(W) if tangent else None), new_internal


def _stress(F, g, sym: bool, constant: bool, m: int):
    """(P, S (None in F), spread) from Ψ's first variation g: m = 1 rows where it is the same
    over the batch (`spread` then applies it to other F), else one per point."""
    n = F.shape[0]
    gshape = (6,) if sym else (3, 3)
    g = np.zeros((m,) + gshape) if not isinstance(g, np.ndarray) else _batch(g, gshape, m)
    if sym:
        S = np.empty((m, 3, 3))
        S[:, _IU[0], _IU[1]] = 2.0 * g
        S[:, _IU[1], _IU[0]] = 2.0 * g
        P = F @ S
        spread = (lambda Fa: (Fa.reshape(-1, 3) @ S[0]).reshape(Fa.shape)) if constant else None   # one GEMM
        return P, S, spread
    P = np.broadcast_to(g, (n, 3, 3))
    spread = (lambda Fa: np.broadcast_to(g, Fa.shape).copy()) if constant else None
    return P, None, spread


def _tangent(F, h, S, sym: bool, constant: bool, m: int) -> np.ndarray:
    """A = ∂²Ψ/∂F∂F (m, 3, 3, 3, 3) from Ψ's second variation h (in C: 4 Mᵀ H M + δ_ik S_JL)."""
    if not sym:
        return (np.zeros((m, 3, 3, 3, 3)) if not isinstance(h, np.ndarray)
                else _batch(h, (3, 3, 3, 3), m).copy())
    A = np.zeros((m, 9, 9))
    if isinstance(h, np.ndarray):             # else a structural zero: Ψ linear in C
        H = _batch(h, (6, 6), m)
        M = _voigt_map(F[:m] if constant else F)
        A += 4.0 * (np.swapaxes(M, 1, 2) @ (H @ M))
    A = A.reshape(m, 3, 3, 3, 3)
    for i in range(3):
        A[:, i, :, i, :] += S
    return A
