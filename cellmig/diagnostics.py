"""What a modeller reads off a run: the monolayer's extent, centroid and stresses.

All quantities are in the current configuration (x = X + u), in μm and kPa, and are
collective: every rank calls them, every rank gets the same numbers.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from cellmig import mechanics
from cellmig.core.probe import Probe


def _F(s, dim):
    return s.grads["u"] + np.eye(dim)


def contact_measure(parts, s, dim):
    F = _F(s, dim)
    if parts.reduction.mixed:
        return np.linalg.det(F)            # volume measure for the slab
    return parts.reduction.contact(F)[0]


def summary(sim, U: np.ndarray, s=None) -> dict:
    """x_min, x_max, x_centroid, sigma_xx_max (and the contact area) for the local array U;
    s: its quadrature state, if the caller has it already."""
    lay, comm, dim = sim.layout, sim.mesh.comm, sim.mesh.dim
    idx, X, _ = lay.field_slices_of_local("u")
    x = X[:, 0] + U[idx[:, 0]]
    lo = comm.allreduce(float(x.min()) if len(x) else np.inf, op=MPI.MIN)
    hi = comm.allreduce(float(x.max()) if len(x) else -np.inf, op=MPI.MAX)
    a = sim.problem.assembler
    s = a.state(0.0, U, None) if s is None else s
    m = contact_measure(sim.parts, s, dim)
    xq = s.X[..., 0] + s.values["u"][..., 0]
    num = comm.allreduce(float((xq * m * a.wdet).sum()))
    den = comm.allreduce(float((m * a.wdet).sum()))
    sxx = mechanics.cauchy_at_points(sim, U)[0][..., 0, 0]     # the committed material state
    smax = comm.allreduce(float(sxx.max()) if sxx.size else -np.inf, op=MPI.MAX)
    return {"x_min": lo, "x_max": hi, "x_centroid": num / den, "sigma_xx_max": smax, "area": den}


def midline_points(sim, n: int = 201) -> np.ndarray:
    """Reference points along x through the middle of the domain (1D: the nodes)."""
    lo, hi = sim.mesh.bounding_box()
    if sim.mesh.dim == 1:
        idx, X, _ = sim.layout.field_slices_of_local("u")
        allx = np.unique(np.concatenate(sim.mesh.comm.allgather(X[:, 0])))
        return allx[:, None]
    mid = 0.5 * (lo + hi)
    if sim.mesh.dim == 3:
        mid[2] = lo[2] + 0.5 * (hi[2] - lo[2])
    xs = np.linspace(lo[0], hi[0], n)
    P = np.tile(mid, (n, 1))
    P[:, 0] = xs
    return P


def profile(sim, U: np.ndarray, n: int = 201):
    """Rows (x, X, sigma_xx, p_x, u_x) along the midline, on rank 0 (None elsewhere)."""
    P = midline_points(sim, n)
    probe = Probe(sim.layout, P)
    u, gu = probe.evaluate(U, "u")
    p, _ = probe.evaluate(U, "p")
    pi = probe.evaluate(U, "Pi")[0] if sim.parts.reduction.mixed else None
    F = gu + np.eye(sim.mesh.dim) if gu is not None else None
    sxx = mechanics.sigma_xx_at(sim, U, probe, F, pi[:, 0] if pi is not None else None)
    if sim.mesh.comm.Get_rank() != 0:
        return None
    keep = ~np.isnan(u[:, 0])
    return np.column_stack([P[keep, 0] + u[keep, 0], P[keep, 0], sxx[keep], p[keep, 0], u[keep, 0]])
