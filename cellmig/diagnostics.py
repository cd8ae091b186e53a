"""What a modeller reads off a run: the monolayer's extent, centroid and stresses.

All quantities are in the current configuration (x = X + u), in μm and kPa, and are
collective: every rank calls them, every rank gets the same numbers.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from cellmig import mechanics
from cellmig.core.probe import Probe


def contact_measure(parts, s):
    """The measure (per reference measure of the mesh) the summary's area and centroids are
    taken over: the reduction's current/reference ratio times its reference weight."""
    red = parts.reduction
    return red.measure_at(s) * red.weight(s.X)


def _extreme(comm, values, positions, op, rtol: float = 1e-9):
    """(value, position) of the largest (op=max) or smallest value over all ranks, with the
    position of the quadrature point where it is. Values within rtol of the extreme count as
    ties (a symmetric monolayer has its extremes at mirror points, equal to round-off) and the
    lexicographically smallest position among them wins: the answer does not depend on the
    partition or the number of ranks."""
    dim = positions.shape[-1]
    v = values.reshape(-1)
    x = positions.reshape(-1, dim)
    big = op is max
    mine = float(v.max() if big else v.min()) if v.size else (-np.inf if big else np.inf)
    best = comm.allreduce(mine, op=MPI.MAX if big else MPI.MIN)
    cand = (float("inf"),) * dim
    if v.size and np.isfinite(best):
        tie = np.abs(v - best) <= rtol * max(abs(best), 1e-300)
        if tie.any():
            xs = x[tie]
            k = np.lexsort(xs.T[::-1])[0]
            cand = tuple(float(c) for c in xs[k])
    pos = min(comm.allgather(cand))
    return best, [c if np.isfinite(c) else np.nan for c in pos]


def _with_position(out, name, vp, dim):
    out[name] = vp[0]
    for k, ax in enumerate("xyz"[:dim]):
        out[f"{name}_{ax}"] = vp[1][k]


def summary(sim, U: np.ndarray, s=None) -> dict:
    """Extents along x (and y in 2D/3D), centroids over the current contact measure, the
    contact area, and the extremes of σ_xx and of the propulsive traction |f̃(E_s) p| at
    quadrature points with their current positions, for the local array U; s: its
    quadrature state, if the caller has it already."""
    lay, comm, dim = sim.layout, sim.mesh.comm, sim.mesh.dim
    # every local quantity first, the reductions after: an error in a plugin's law on one
    # rank is raised before this rank enters any collective call (no rank left waiting)
    idx, X, _ = lay.field_slices_of_local("u")
    a = sim.problem.assembler
    s = a.state(0.0, U, None) if s is None else s
    red = sim.parts.reduction
    m = contact_measure(sim.parts, s)
    xq = red.positions(s.X, s.values["u"])
    # σ where the momentum term is integrated, at the committed internal variables
    sig, _, xs_sig = mechanics.cauchy_at_points(sim, U, s)
    sxx = sig[..., 0, 0]
    f = sim.parts.traction.value(sim.parts.substrate.value(xq))
    traction = np.abs(f) * np.linalg.norm(s.values["p"], axis=-1)
    axes = red.summary_axes
    xn = red.positions(X, U[idx])
    xs = [xn[:, k] for k in range(len(axes))]
    out = {}
    for k, ax in enumerate(axes):
        out[f"{ax}_min"] = comm.allreduce(float(xs[k].min()) if len(xs[k]) else np.inf, op=MPI.MIN)
        out[f"{ax}_max"] = comm.allreduce(float(xs[k].max()) if len(xs[k]) else -np.inf, op=MPI.MAX)
    den = comm.allreduce(float((m * s.weights).sum()))
    for k, ax in enumerate(axes):
        out[f"{ax}_centroid"] = comm.allreduce(float((xq[..., k] * m * s.weights).sum())) / den
    out["area"] = den
    _with_position(out, "sigma_xx_max", _extreme(comm, sxx, xs_sig, max), dim)
    _with_position(out, "sigma_xx_min", _extreme(comm, sxx, xs_sig, min), dim)
    _with_position(out, "propulsive_traction_max", _extreme(comm, traction, xq, max), dim)
    return out


def midline_points(sim, n: int = 201) -> np.ndarray:
    """Reference points of the profile (the reduction's: along x through the middle of the
    domain; a 1D mesh's nodes)."""
    return sim.parts.reduction.profile_points(sim.mesh, sim.layout, n)


def profile(sim, U: np.ndarray, n: int = 201, points: np.ndarray | None = None):
    """Rows (x, X, sigma_xx, p_x, u_x) along the midline (or at the reference `points`), on
    rank 0 (None elsewhere)."""
    P = midline_points(sim, n) if points is None else points
    probe = Probe(sim.layout, P)
    probed = {f.name: probe.evaluate(U, f.name) for f in sim.layout.fields}
    u, p = probed["u"][0], probed["p"][0]
    sxx = mechanics.sigma_xx_at(sim, U, probe, probed)
    if sim.mesh.comm.Get_rank() != 0:
        return None
    keep = ~np.isnan(u[:, 0])
    x = sim.parts.reduction.positions(P, u)
    return np.column_stack([x[keep, 0], P[keep, 0], sxx[keep], p[keep, 0], u[keep, 0]])
