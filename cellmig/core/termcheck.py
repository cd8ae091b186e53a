"""The term checker: every g-block of a pointwise term against central differences of its f's.

Wrong tangents are the commonest fault of hand-written material routines; here they are
found by comparing, at random admissible states, each block g0..g3 (and the rate blocks)
with (f(z + h) − f(z − h)) / 2h in each input. A report names the block, the worst error
and the scale it is measured against.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .terms import QuadState, Term, check_declared, expand_compact


@dataclass
class BlockReport:
    test: str
    trial: str
    block: str
    rate: bool
    error: float      # max |analytic − FD|
    scale: float      # max(|FD|, |analytic|, floor)
    ok: bool

    def __str__(self):
        kind = "rate " if self.rate else ""
        flag = "ok  " if self.ok else "FAIL"
        return (f"{flag} {kind}{self.block}[{self.test},{self.trial}]  "
                f"max error {self.error:.2e} (relative {self.error / self.scale:.2e})")


def random_state(fields: dict[str, int], dim: int, rng, nc: int = 3, nq: int = 4, t: float = 0.37,
                 value_scale: float = 0.3, grad_scale: float = 0.15, X_scale: float = 1.0) -> QuadState:
    vals = {n: value_scale * rng.standard_normal((nc, nq, k)) for n, k in fields.items()}
    grads = {n: grad_scale * rng.standard_normal((nc, nq, k, dim)) for n, k in fields.items()}
    rates = {n: value_scale * rng.standard_normal((nc, nq, k)) for n, k in fields.items()}
    X = X_scale * rng.uniform(-1.0, 1.0, (nc, nq, dim))
    s = QuadState(t=t, X=X, values=vals, grads=grads, rates=rates, dt=0.1)
    n = rng.standard_normal((nc, nq, dim))
    s.normal = n / np.linalg.norm(n, axis=-1, keepdims=True)   # read by face terms only
    return s


def _copy(s: QuadState) -> QuadState:
    out = QuadState(t=s.t, X=s.X, values={k: v.copy() for k, v in s.values.items()},
                    grads={k: v.copy() for k, v in s.grads.items()},
                    rates={k: v.copy() for k, v in s.rates.items()}, dt=s.dt,
                    internal=s.internal)   # a fresh cache: perturbed states share nothing
    if hasattr(s, "normal"):                      # a face state: the reference outward normal
        out.normal = s.normal
    return out


NOISE = 1e3   # round-off of a central difference, in units of eps·|f|/step (generous)


def check_term(term: Term, state: QuadState, rtol: float = 1e-6, h: float = 1e-6,
               floor: float = 0.0) -> list[BlockReport]:
    """Compare every g-block of `term` at `state` with central differences.

    A block passes if max|analytic − FD| <= rtol·scale + noise, scale = max(|FD|, |analytic|).
    The noise is the round-off of the difference quotient itself, NOISE·eps·max|f|/step for
    the f the block differentiates — relative to the term's own size, so a small block (γ =
    1e-5) is checked to rtol as a large one is, and a block that is zero is recognised as
    such whatever the units (`floor` adds an absolute allowance, 0 by default). A term
    returning a block for a coupling it does not declare is an error (UndeclaredCoupling)."""
    base = term.evaluate(state, jacobian=True)
    check_declared(term, base)
    eps = np.finfo(float).eps
    reports = []
    nc, nq = state.shape
    for trial in sorted(set(term.trials)):
        for rate in (False, True):
            for kind in ("value", "grad"):
                if rate and kind == "grad":
                    continue
                src = state.rates if rate else (state.values if kind == "value" else state.grads)
                arr = src[trial]
                inner = arr.shape[2:]
                fd = {}
                for idx in np.ndindex(*inner):
                    sp, sm = _copy(state), _copy(state)
                    tgt_p = sp.rates if rate else (sp.values if kind == "value" else sp.grads)
                    tgt_m = sm.rates if rate else (sm.values if kind == "value" else sm.grads)
                    step = h * max(1.0, float(np.abs(arr[(slice(None), slice(None)) + idx]).max()))
                    tgt_p[trial][(slice(None), slice(None)) + idx] += step
                    tgt_m[trial][(slice(None), slice(None)) + idx] -= step
                    cp, cm = term.evaluate(sp, jacobian=False), term.evaluate(sm, jacobian=False)
                    for which in ("f0", "f1"):
                        for test in set(getattr(cp, which)) | set(getattr(cm, which)):
                            dp = getattr(cp, which).get(test)
                            dm_ = getattr(cm, which).get(test)
                            dp = dp if dp is not None else 0.0 * dm_
                            dm_ = dm_ if dm_ is not None else 0.0 * dp
                            d = (dp - dm_) / (2 * step)
                            fd.setdefault((which, test), {})[idx] = d
                for (which, test), cols in fd.items():
                    block = {("f0", "value"): "g0", ("f0", "grad"): "g1",
                             ("f1", "value"): "g2", ("f1", "grad"): "g3"}[(which, kind)]
                    out_shape = getattr(base, which)[test].shape[2:]
                    num = np.zeros((nc, nq) + out_shape + inner)
                    for idx, d in cols.items():
                        num[(Ellipsis,) + idx] = d
                    store = base.gt if rate else base.g
                    ana = store.get((test, trial), {}).get(block)
                    if ana is not None:
                        ana = expand_compact(block, ana, out_shape[0])
                    ana = np.zeros_like(num) if ana is None else np.broadcast_to(ana, num.shape)
                    err = float(np.abs(ana - num).max())
                    fmag = float(np.abs(getattr(base, which)[test]).max())
                    noise = NOISE * eps * fmag / h + floor     # h: the smallest step taken
                    scale = max(float(np.abs(num).max()), float(np.abs(ana).max()), noise, 1e-300)
                    if scale <= noise and err <= noise:
                        continue   # structurally zero block, correctly absent
                    reports.append(BlockReport(test, trial, block, rate, err, scale, err <= rtol * scale + noise))
    return reports


def assert_term(term: Term, state: QuadState, **kw) -> list[BlockReport]:
    reports = check_term(term, state, **kw)
    bad = [r for r in reports if not r.ok]
    if bad:
        raise AssertionError(f"{type(term).__name__}: wrong tangents\n" + "\n".join(map(str, bad)))
    return reports
