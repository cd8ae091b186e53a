"""Small batched tensor helpers for the physics terms (shapes (..., d, d))."""
from __future__ import annotations

import numpy as np


def identity_plus(grad_u: np.ndarray) -> np.ndarray:
    """F = I + ∇u for (..., d, d)."""
    d = grad_u.shape[-1]
    return grad_u + np.eye(d)


def det_inv(F: np.ndarray):
    """det F and F⁻¹ for (..., d, d) with d ≤ 3, closed form (faster than LAPACK on tiny batches)."""
    d = F.shape[-1]
    if d == 1:
        J = F[..., 0, 0]
        return J, 1.0 / F
    if d == 2:
        a, b, c, e = F[..., 0, 0], F[..., 0, 1], F[..., 1, 0], F[..., 1, 1]
        J = a * e - b * c
        inv = np.stack([np.stack([e, -b], -1), np.stack([-c, a], -1)], -2) / J[..., None, None]
        return J, inv
    J = np.linalg.det(F)
    return J, np.linalg.inv(F)


def cofactor_derivative(J: np.ndarray, FinvT: np.ndarray) -> np.ndarray:
    """∂cof(F)_iJ/∂F_aB = (cof_iJ cof_aB − cof_iB cof_aJ)/J with cof = J F⁻ᵀ: (..., d, d, d, d)."""
    cof = J[..., None, None] * FinvT
    return (np.einsum("...iJ,...aB->...iJaB", cof, cof) - np.einsum("...iB,...aJ->...iJaB", cof, cof)) / J[..., None, None, None, None]
