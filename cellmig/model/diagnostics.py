"""What a modeller reads off a run: the monolayer's extent, centroid and stresses.

All quantities are in the current configuration (x = X + u), in μm and kPa, and are
collective: every rank calls them, every rank gets the same numbers.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from cellmig.model import mechanics
from cellmig.core.probe import Probe, octant_shifts


def contact_measure(parts, s):
    """The measure (per reference measure of the mesh) the summary's area and centroids are
    taken over: the reduction's current/reference ratio times its reference weight."""
    red = parts.reduction
    return red.measure_at(s) * red.weight(s.X)


def _local_extreme(values, big: bool):
    """This rank's largest (big) or smallest value (±inf where it has none)."""
    v = values.reshape(-1)
    return float(v.max() if big else v.min()) if v.size else (-np.inf if big else np.inf)


def _tie_position(values, positions, best: float, rtol: float = 1e-9):
    """This rank's candidate position for the extreme `best` (over all ranks): values within
    rtol of it count as ties (a symmetric monolayer has its extremes at mirror points, equal
    to round-off) and the lexicographically smallest position among them is the candidate;
    (inf, …) where this rank has none."""
    dim = positions.shape[-1]
    v = values.reshape(-1)
    x = positions.reshape(-1, dim)
    if v.size and np.isfinite(best):
        tie = np.abs(v - best) <= rtol * max(abs(best), 1e-300)
        if tie.any():
            xs = x[tie]
            k = np.lexsort(xs.T[::-1])[0]
            return tuple(float(c) for c in xs[k])
    return (float("inf"),) * dim


def _with_position(out, name, best, pos):
    """The extreme and the smallest candidate position over the ranks: the answer does not
    depend on the partition or the number of ranks."""
    out[name] = best
    for k, ax in enumerate("xyz"[:len(pos)]):
        out[f"{name}_{ax}"] = pos[k] if np.isfinite(pos[k]) else np.nan


def summary(sim, U: np.ndarray, s=None) -> dict:
    """Extents along x (and y in 2D/3D), centroids over the current contact measure, the
    contact area, and the extremes of σ_xx and of the propulsive traction |f̃(E_s) p| at
    quadrature points with their current positions, for the local array U; s: its
    quadrature state, if the caller has it already.

    Three collective calls in all (one MAX, one SUM, one gather of the extremes' candidate
    positions), not one per number: a history row is made at every step."""
    lay, comm = sim.layout, sim.mesh.comm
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
    mw = m * s.weights
    # the largest of: each axis's max and −min of the node positions, σ_xx's max and −min,
    # the traction's max (a min as −max of −v: exact)
    high = []
    for k in range(len(axes)):
        x = xn[:, k]
        high += [float(x.max()) if len(x) else -np.inf, -float(x.min()) if len(x) else -np.inf]
    high += [_local_extreme(sxx, True), -_local_extreme(sxx, False), _local_extreme(traction, True)]
    sums = [float(mw.sum())] + [float((xq[..., k] * m * s.weights).sum()) for k in range(len(axes))]
    high, sums = np.array(high), np.array(sums)
    if comm.Get_size() > 1:
        h, t = np.empty_like(high), np.empty_like(sums)
        comm.Allreduce(high, h, op=MPI.MAX)
        comm.Allreduce(sums, t, op=MPI.SUM)
        high, sums = h, t
    out = {}
    for k, ax in enumerate(axes):
        out[f"{ax}_min"] = -float(high[2 * k + 1])
        out[f"{ax}_max"] = float(high[2 * k])
    den = float(sums[0])
    for k, ax in enumerate(axes):
        out[f"{ax}_centroid"] = float(sums[1 + k]) / den
    out["area"] = den
    n = 2 * len(axes)
    best = {"sigma_xx_max": float(high[n]), "sigma_xx_min": -float(high[n + 1]),
            "propulsive_traction_max": float(high[n + 2])}
    cand = [_tie_position(sxx, xs_sig, best["sigma_xx_max"]), _tie_position(sxx, xs_sig, best["sigma_xx_min"]),
            _tie_position(traction, xq, best["propulsive_traction_max"])]
    if comm.Get_size() > 1:
        every = comm.allgather(cand)
        cand = [min(c[i] for c in every) for i in range(3)]
    for name, pos in zip(best, cand):
        _with_position(out, name, best[name], pos)
    return out


def midline_points(sim, n: int = 201) -> np.ndarray:
    """Reference points of the profile (the reduction's: along x through the middle of the
    domain; a 1D mesh's nodes)."""
    return sim.parts.reduction.profile_points(sim.mesh, sim.layout, n)


def _sigma_xx_by(sim, U: np.ndarray, probe):
    """σ_xx at the points of one more probe of the profile (another side of its cells)."""
    return mechanics.sigma_xx_at(sim, U, probe, {f.name: probe.evaluate(U, f.name) for f in sim.layout.fields})


def profile(sim, U: np.ndarray, n: int = 201, points: np.ndarray | None = None):
    """Rows (x, X, sigma_xx, p_x, u_x) along the midline (or at the reference `points`), on
    rank 0 (None elsewhere). σ_xx, which jumps across faces, is the mean of the cells' values
    around a point on a face (1D: the two cells at a node; 2D/3D: the cells towards each of
    the 2^d octants), the same on any number of ranks."""
    P = midline_points(sim, n) if points is None else points
    shifts = octant_shifts(P, lambda: sim.reference_box)      # (the box is asked for in 2D/3D only)
    probe = Probe(sim.layout, P, shift=shifts[0])
    probed = {f.name: probe.evaluate(U, f.name) for f in sim.layout.fields}
    u, p = probed["u"][0], probed["p"][0]
    sxx = mechanics.sigma_xx_at(sim, U, probe, probed)
    if len(shifts) > 1:
        # σ_xx jumps across the faces of a 2D/3D mesh too, and the midline runs along faces
        # and through vertices: the mean over the cells towards each octant of each point (a
        # point inside a cell gets its cell's value every time), the same on any number of
        # ranks; a point one of the probes misses (just outside the mesh) averages the others
        total = None if sxx is None else np.nan_to_num(sxx)
        count = None if sxx is None else np.isfinite(sxx).astype(float)
        for s in shifts[1:]:
            s_other = _sigma_xx_by(sim, U, Probe(sim.layout, P, shift=s))
            if s_other is not None:
                total += np.nan_to_num(s_other)
                count += np.isfinite(s_other)
        if sxx is not None:
            sxx = np.where(count > 0, total / np.maximum(count, 1.0), np.nan)
    elif probe.two_sided:
        # σ_xx jumps at the nodes of a 1D mesh (P1: one value a cell): there the mean of the
        # two cells' values, as symmetric as the scene (a point inside a cell gets its
        # cell's value twice: a + a = 2a)
        s_right = _sigma_xx_by(sim, U, Probe(sim.layout, P, side="right"))
        if s_right is not None:
            sxx = 0.5 * (sxx + s_right)
    if sim.mesh.comm.Get_rank() != 0:
        return None
    keep = ~np.isnan(u[:, 0])
    x = sim.parts.reduction.positions(P, u)
    return np.column_stack([x[keep, 0], P[keep, 0], sxx[keep], p[keep, 0], u[keep, 0]])
