"""Small batched tensor helpers for the physics terms (shapes (..., d, d))."""
from __future__ import annotations

import numpy as np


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
    # cofactor expansion: faster than np.linalg.det + inv on (cells × points) batches
    a, b, c = F[..., 0, 0], F[..., 0, 1], F[..., 0, 2]
    d, e, f = F[..., 1, 0], F[..., 1, 1], F[..., 1, 2]
    g, h, i = F[..., 2, 0], F[..., 2, 1], F[..., 2, 2]
    c00, c10, c20 = e * i - f * h, f * g - d * i, d * h - e * g
    J = a * c00 + b * c10 + c * c20
    adj = np.empty(np.broadcast_shapes(F.shape))
    adj[..., 0, 0], adj[..., 1, 0], adj[..., 2, 0] = c00, c10, c20
    adj[..., 0, 1], adj[..., 1, 1], adj[..., 2, 1] = c * h - b * i, a * i - c * g, b * g - a * h
    adj[..., 0, 2], adj[..., 1, 2], adj[..., 2, 2] = b * f - c * e, c * d - a * f, a * e - b * d
    with np.errstate(divide="ignore", invalid="ignore"):   # det F = 0 is the caller's domain error
        adj /= J[..., None, None]
    return J, adj


def cofactor_derivative(J: np.ndarray, FinvT: np.ndarray) -> np.ndarray:
    """∂cof(F)_iJ/∂F_aB = (cof_iJ cof_aB − cof_iB cof_aJ)/J with cof = J F⁻ᵀ: (..., d, d, d, d)."""
    cof = J[..., None, None] * FinvT
    return (np.einsum("...iJ,...aB->...iJaB", cof, cof) - np.einsum("...iB,...aJ->...iJaB", cof, cof)) / J[..., None, None, None, None]
