"""Pointwise terms: the physics interface of the assembler (PetscDS-style, in numpy).

A term sees, vectorised over (cells, quadrature points), the values, reference gradients
and time rates of every field, the reference coordinates X and the time t (a `QuadState`),
and returns a `Contribution`:

    f0[test]  (nc, nq, nk)          coefficient of the test function's value
    f1[test]  (nc, nq, nk, d)       coefficient of the test function's gradient
    g[(test, trial)]  = {"g0": (nc,nq,nk,nl),     ∂f0/∂u
                         "g1": (nc,nq,nk,nl,d),   ∂f0/∂∇u
                         "g2": (nc,nq,nk,d,nl),   ∂f1/∂u
                         "g3": (nc,nq,nk,d,nl,d)} ∂f1/∂∇u
    gt[(test, trial)] = the same blocks for derivatives with respect to the trial's rate u̇

so that the residual is Σ ∫ f0·v + f1:∇v and the Jacobian is ∂F/∂U + shift ∂F/∂U̇.

Two compact forms save most of the work where a block is the same for every component
(mass, friction, isotropic diffusion): g0 of shape (nc, nq) means s δ_kl, and g3 of shape
(nc, nq, d, d) means δ_kl G_de.
A third form, `Factored`, keeps a g1, g2 or g3 block as a sum of products of small
per-point factors (a ⊗ b, its transpose-swapped twin, a Kronecker product): hyperelastic
and diffusion tangents have that structure, and the assembler turns each part into an
element matrix with one batched matmul over the points instead of forming the dense
(nc, nq, 3, 3, 3, 3) array (and caches the element matrix of a part that is the same at
every point, e.g. μ ∇φ·∇φ). A term that returns plain arrays works as before.
Because everything is pointwise, `cellmig.core.termcheck` can verify every g-block of
every term against finite differences of its f's.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np



class DomainError(ArithmeticError):
    """A state outside the domain of a term (e.g. det F ≤ 0). Defined here, beside Term and
    without PETSc, so that the physics (and `cellmig validate`) import without PETSc."""

@dataclass
class QuadState:
    """Everything a term may read at the quadrature points of a batch of cells."""
    t: float
    X: np.ndarray                       # (nc, nq, dim) reference coordinates
    values: dict[str, np.ndarray]       # (nc, nq, nk)
    grads: dict[str, np.ndarray]        # (nc, nq, nk, dim) gradient w.r.t. X
    rates: dict[str, np.ndarray]        # (nc, nq, nk)
    dt: float = 0.0                     # the step being taken (0 outside time stepping)
    internal: dict[str, np.ndarray] = field(default_factory=dict)  # committed internal variables
    weights: np.ndarray | None = None   # (nc, nq) quadrature weight × |det J|: ∫ f dX ≈ Σ f·weights
    cache: dict = field(default_factory=dict)   # quantities several terms share (F, J, F⁻¹, …)

    def cached(self, key, fn):
        """fn() once per state: terms share kinematics instead of recomputing them."""
        cache = self.cache
        if key in cache:
            return cache[key]
        value = cache[key] = fn()
        return value

    @property
    def dim(self) -> int:
        return self.X.shape[-1]

    @property
    def shape(self) -> tuple[int, int]:
        return self.X.shape[:2]


class Contribution:
    """A term's f0, f1, g and gt (and its trial internal variables). A plain class with
    slots, not a dataclass: every term makes one per residual, and on a 1D strip the
    dataclass's five default factories were a tenth of a term's cost."""
    __slots__ = ("f0", "f1", "g", "gt", "internal")

    def __init__(self, f0=None, f1=None, g=None, gt=None, internal=None):
        self.f0: dict[str, np.ndarray] = {} if f0 is None else f0
        self.f1: dict[str, np.ndarray] = {} if f1 is None else f1
        self.g: dict[tuple[str, str], dict[str, np.ndarray]] = {} if g is None else g
        self.gt: dict[tuple[str, str], dict[str, np.ndarray]] = {} if gt is None else gt
        self.internal: dict[str, np.ndarray] = {} if internal is None else internal   # trial internal variables

    def __repr__(self):
        return f"Contribution(f0={self.f0!r}, f1={self.f1!r}, g={self.g!r}, gt={self.gt!r}, internal={self.internal!r})"

    def add(self, kind: str, name: str, arr: np.ndarray) -> None:
        store = getattr(self, kind)
        store[name] = store[name] + arr if name in store else arr

    def add_g(self, test: str, trial: str, block: str, arr: np.ndarray, rate: bool = False) -> None:
        store = (self.gt if rate else self.g).setdefault((test, trial), {})
        if block not in store:
            store[block] = arr
            return
        old = store[block]
        if isinstance(old, Factored) or isinstance(arr, Factored):
            store[block] = (old if isinstance(old, Factored) else Factored(block, rest=old)) + arr
            return
        store[block] = add_plain(block, old, arr)

    def merge(self, other: "Contribution") -> None:
        for kind in ("f0", "f1"):
            for k, v in getattr(other, kind).items():
                self.add(kind, k, v)
        for rate, src in ((False, other.g), (True, other.gt)):
            for (a, b), blocks in src.items():
                for blk, v in blocks.items():
                    self.add_g(a, b, blk, v, rate=rate)
        self.internal.update(other.internal)


def add_plain(block: str, old: np.ndarray, arr: np.ndarray) -> np.ndarray:
    """The sum of two plain blocks; one compact and one full add in the full form."""
    if old.ndim != arr.ndim:
        nk = (old if old.ndim > arr.ndim else arr).shape[2]
        old, arr = expand_compact(block, old, nk), expand_compact(block, arr, nk)
    return old + arr


def is_compact(block: str, arr: np.ndarray) -> bool:
    return not isinstance(arr, Factored) and ((block == "g0" and arr.ndim == 2) or (block == "g3" and arr.ndim == 4))


def expand_compact(block: str, arr: np.ndarray, nk: int) -> np.ndarray:
    """The full form of a compact or factored block (a full block is returned as it is)."""
    if isinstance(arr, Factored):
        return arr.dense(nk)
    if not is_compact(block, arr):
        return arr
    if block == "g0":
        return arr[..., None, None] * np.eye(nk)
    return np.einsum("kl,cqde->cqkdle", np.eye(nk), arr)


# the dense form of each part, (…, a-axes), (…, b-axes) -> the block's axes
_DENSE = {("g1", "outer"): "...k,...le->...kle",      # g1[k,l,e] = a[k] b[l,e]
          ("g2", "outer"): "...kd,...l->...kdl",      # g2[k,d,l] = a[k,d] b[l]
          ("g3", "outer"): "...kd,...le->...kdle",    # g3[k,d,l,e] = a[k,d] b[l,e]
          ("g3", "swap"): "...ke,...ld->...kdle",     # g3[k,d,l,e] = a[k,e] b[l,d]
          ("g3", "kron"): "...kl,...de->...kdle"}     # g3[k,d,l,e] = a[k,l] b[d,e]


class Factored:
    """A g1, g2 or g3 block as Σ s·(a ∘ b) over parts, plus an optional plain `rest`.

    Each part is (kind, s, a, b) with s a per-point scalar (nc, nq) or None (1), and the
    factors a, b of shape (nc, nq, ·) or without the two leading axes (the same at every
    point). Kinds (test component k, test gradient d, trial component l, trial gradient e):

        outer  g1[k,l,e] = s a[k] b[l,e]     g2[k,d,l] = s a[k,d] b[l]     g3[k,d,l,e] = s a[k,d] b[l,e]
        swap   g3[k,d,l,e] = s a[k,e] b[l,d]
        kron   g3[k,d,l,e] = s a[k,l] b[d,e]        (δ_kl G_de, the compact form, is kron(I, G))

    E.g. the pressure part of the mixed solid's tangent, −Π ∂cof F/∂F = −Π/J (cof ⊗ cof −
    cof ⊠ cof), is one outer and one swap part: 2 × 18 numbers a point instead of 81.
    `dense()` gives the plain block (the term checker compares that); `+` adds parts or a
    plain array; `x * block` scales by a number or a per-point (nc, nq) array.
    """

    def __init__(self, block: str, parts=(), rest=None):
        if block not in ("g1", "g2", "g3"):
            raise ValueError(f"a factored block is g1, g2 or g3, not {block!r}")
        self.block, self.parts, self.rest = block, list(parts), rest

    def add(self, kind: str, a, b, s=None) -> "Factored":
        if (self.block, kind) not in _DENSE:
            raise ValueError(f"no {kind!r} part for a {self.block} block")
        self.parts.append((kind, s, a, b))
        return self

    def __add__(self, other):
        out = Factored(self.block, self.parts, self.rest)
        if isinstance(other, Factored):
            out.parts += other.parts
            other = other.rest
        if other is not None:
            out.rest = other if out.rest is None else add_plain(self.block, out.rest, other)
        return out

    __radd__ = __add__

    def __mul__(self, x):
        x = np.asarray(x, float)
        parts = [(k, x if s is None else s * x, a, b) for k, s, a, b in self.parts]
        rest = None if self.rest is None else self.rest * (x if x.ndim == 0 else
                                                          x.reshape(x.shape + (1,) * (self.rest.ndim - 2)))
        return Factored(self.block, parts, rest)

    __rmul__ = __mul__

    def dense(self, nk: int | None = None) -> np.ndarray:
        """The plain (full) block; nk: the test field's components (for a compact `rest`)."""
        total = None
        for kind, s, a, b in self.parts:
            d = np.einsum(_DENSE[(self.block, kind)], a, b)
            if s is not None:
                d = s.reshape(s.shape + (1,) * (d.ndim - s.ndim)) * d
            total = d if total is None else total + d
        if self.rest is not None:
            r = self.rest
            if is_compact(self.block, r):
                r = expand_compact(self.block, r, nk if nk is not None else r.shape[-1])
            total = r if total is None else total + r
        return total


class UndeclaredCoupling(ValueError):
    """A term returned an f or a g-block for a field pair it does not declare."""


def check_declared(term, c: "Contribution") -> None:
    """A term's contribution may only use its declared tests and couplings: a block outside
    them would be silently dropped from the Jacobian (or, for f0/f1, break its consistency
    with the residual)."""
    tests = set(term.tests)
    for kind in ("f0", "f1"):
        for name in getattr(c, kind):
            if name not in tests:
                raise UndeclaredCoupling(f"term {type(term).__name__} returned {kind}[{name}] but does not "
                                         f"declare {name!r} among its tests {tuple(term.tests)}")
    pairs = term.couplings()
    for rate, store in ((False, c.g), (True, c.gt)):
        for (a, b), blocks in store.items():
            if (a, b) not in pairs and blocks:
                blk = sorted(blocks)[0]
                raise UndeclaredCoupling(
                    f"term {type(term).__name__} returned a {'rate ' if rate else ''}{blk} block for the coupling "
                    f"({a}, {b}) that it does not declare (its couplings: {sorted(pairs)}); add {b!r} to its "
                    f"trials (or {a!r} to its tests), or drop the block")


class Term:
    """Base class of a pointwise term. Subclasses set `tests`/`trials` and `evaluate`."""

    #: fields whose test functions this term contributes to
    tests: tuple[str, ...] = ()
    #: fields whose values/gradients/rates it reads (its Jacobian's columns)
    trials: tuple[str, ...] = ()
    #: name -> shape per quadrature point of internal variables (e.g. viscous strains)
    internal_variables: dict[str, tuple[int, ...]] = {}
    #: a boundary region to integrate over instead of the cells (cellmig.core.facets)
    region: str | None = None

    def couplings(self) -> set[tuple[str, str]]:
        return {(a, b) for a in self.tests for b in self.trials}

    def quadrature_degree(self, field_degrees: dict[str, int]) -> int | None:
        """The polynomial degree of this term's integrand for these field degrees, where it
        has one (the assembler then uses the cheapest rule exact for it); None: use the
        problem's rule."""
        return None

    def evaluate(self, s: QuadState, jacobian: bool) -> Contribution:  # pragma: no cover
        raise NotImplementedError

    def initial_internal(self, shape: tuple[int, int]) -> dict[str, np.ndarray]:
        return {k: np.zeros(shape + tuple(v)) for k, v in self.internal_variables.items()}

    def describe(self) -> dict[str, Any]:
        return {"term": type(self).__name__, "tests": self.tests, "trials": self.trials}
