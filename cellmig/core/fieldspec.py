"""What a field and a Dirichlet condition are, apart from their PETSc layout (cellmig.core.fields):
importable without PETSc, so that declaring a reduction's fields and conditions (and
`cellmig validate/schema/plugins`, which load the registered types) does not start PETSc."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np


@dataclass(frozen=True)
class Field:
    name: str
    ncomp: int = 1
    degree: int = 1

    def __post_init__(self):
        if self.degree not in (1, 2):
            raise ValueError(f"field {self.name!r}: Lagrange degree {self.degree} (P1 and P2 exist)")


BCValue = Callable[[np.ndarray, float], np.ndarray]  # (coords (n, dim), t) -> (n,) or (n, ncomp)


@dataclass
class DirichletBC:
    """u_field[components] = value(x, t) on a named region.

    value: a number, or a callable of node coordinates (n, dim) and t returning (n,) for one
    component or (n, len(components)). rate: d value/dt with the same signature; if omitted
    it is taken by a central difference of `value` (exact for constants and for linear t).
    """
    field: str
    region: str
    value: float | BCValue = 0.0
    components: Sequence[int] | None = None
    rate: float | BCValue | None = None

    def _call(self, fn, x, t, ncomp):
        if callable(fn):
            v = np.asarray(fn(x, t), dtype=float)
        else:
            v = np.full(len(x), float(fn))
        v = v.reshape(len(x), -1)
        return np.broadcast_to(v, (len(x), ncomp))

    def values(self, x, t, ncomp):
        return self._call(self.value, x, t, ncomp)

    def rates(self, x, t, ncomp):
        if self.rate is not None:
            return self._call(self.rate, x, t, ncomp)
        if not callable(self.value):
            return np.zeros((len(x), ncomp))
        eps = 1e-6 * max(1.0, abs(t))
        return (self.values(x, t + eps, ncomp) - self.values(x, t - eps, ncomp)) / (2 * eps)
