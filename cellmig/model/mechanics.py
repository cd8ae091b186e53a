"""The mechanical state a run reports, from the same material state as the equations.

Stresses are evaluated where the momentum term is integrated (its quadrature rule, where a
viscoelastic law keeps its internal variables), at the *committed* internal variables (a
zero step, so they do not evolve): history.csv, profile.csv and the VTK series all report
the stress of the accepted state, relaxed branches included. The traction uses the time
scheme's own rate u̇ of the last accepted step (Problem.commit).

Arrays written to the field series (names carry their units; docs/outputs.md):

    cell data   "sigma [kPa]"     Cauchy stress (3×3; plane stress: σ_zz = 0), cell average
                "sigma_xx [kPa]"  its xx component
                "J [-]"           area ratio (strip: λ, membrane: det F₂) or volume ratio (solid)
                "height [um]"     current monolayer height h0/J (strip, membrane)
    point data  "traction [kPa]"  T = f̃(E_s(x)) p − ζ u̇ on the substrate, per current contact area
                "E_s [kPa]"       substrate modulus at the current position x = X + u
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from cellmig.physics.terms import Momentum


def momentum_term(sim):
    for t in sim.problem.assembler.terms:
        if isinstance(t, Momentum):
            return t
    return None


def cauchy_at_points(sim, U: np.ndarray, main_state=None):
    """(σ (nc, nq, k, k) (the reduction's stress_at), the quadrature state, current positions x (nc, nq, d)) at
    the momentum term's quadrature points. main_state: U's state on the main rule, if the
    caller has it (reused when the momentum term is integrated there, as for P2)."""
    a = sim.problem.assembler
    term = momentum_term(sim)
    s = a.state_for(term, 0.0, U, None, main_state)
    red, mat = sim.parts.reduction, sim.parts.material
    internal = {k: s.internal[k] for k in term.internal_variables if k in s.internal}
    sig = red.stress_at(mat, s, internal or None)
    return sig, s, red.positions(s.X, s.values["u"])


def _cell_average(q, w):
    """Weighted average over the quadrature points of each cell: q (nc, nq, ...), w (nc, nq)."""
    ww = w / w.sum(axis=1, keepdims=True)
    return np.einsum("cq...,cq->c...", q, ww)


def _full3(sig):
    d = sig.shape[-1]
    if d == 3:
        return sig
    out = np.zeros(sig.shape[:-2] + (3, 3))
    out[..., :d, :d] = sig
    return out


def cell_arrays(sim, U: np.ndarray) -> dict:
    sig, s, _ = cauchy_at_points(sim, U)
    red = sim.parts.reduction
    sc = _cell_average(sig, s.weights)
    out = {"sigma [kPa]": _full3(sc).reshape(len(sc), 9), "sigma_xx [kPa]": sc[:, 0, 0],
           "J [-]": _cell_average(red.measure_at(s), s.weights)}
    h = red.height_at(s, sim.parts.h0)
    if h is not None:
        out["height [um]"] = _cell_average(h, s.weights)
    return out


def point_arrays(sim, U: np.ndarray, series) -> dict:
    """Traction and E_s at the output points of a VTK series (its `point_values`)."""
    dim = sim.mesh.dim
    u = series.point_values(U, "u")
    x = sim.parts.reduction.positions(series.xyz[:, :dim], u)
    sub, law = sim.parts.substrate, sim.parts.traction
    E = np.broadcast_to(sub.value(x), (len(x),)).astype(float)
    p = series.point_values(U, "p")
    v = series.point_values(sim.problem.committed_rates, "u")
    T = law.value(E)[:, None] * p - law.zeta * v
    k = sim.parts.reduction.substrate_plane
    if k is not None:
        T[:, k:] = 0.0                          # the substrate pulls in its plane only
    return {"traction [kPa]": T, "E_s [kPa]": E}


def sigma_xx_at(sim, U: np.ndarray, probe, probed: dict):
    """σ_xx at a probe's points, on rank 0: the fields from the probe (probed: {field:
    (values, gradients)} as Probe.evaluate returns them), the internal variables of the
    nearest quadrature point(s) of the momentum rule in the cell that holds the point. Cell
    values for P1 (F and the internal variables are constant per cell)."""
    a = sim.problem.assembler
    term = momentum_term(sim)
    committed = a.internal_variables()
    names = [k for k in term.internal_variables if k in committed]
    idx = np.flatnonzero(probe.mine)
    local = {}
    if names and len(idx):
        c = probe.cell[idx]
        Xq, _ = a.quadrature_points(term)
        d2 = ((Xq[c] - probe.points[idx][:, None, :]) ** 2).sum(axis=-1)
        # the nearest points, ties averaged: which of two equidistant points comes first
        # follows the cell's local numbering, which may differ from partition to partition
        w = (d2 <= d2.min(axis=1, keepdims=True) * (1 + 1e-9) + 1e-30).astype(float)
        w /= w.sum(axis=1, keepdims=True)
        local = {k: np.einsum("nq,nq...->n...", w, committed[k][c]) for k in names}
    parts = sim.mesh.comm.gather((idx, local), root=0)
    if sim.mesh.comm.Get_rank() != 0:
        return None
    internal = None
    if names:
        internal = {}
        for k in names:
            shape = committed[k].shape[2:]
            H = np.zeros((len(probe.points),) + shape)
            for i, loc in parts:
                if len(i):
                    H[i] = loc[k]
            internal[k] = H
    red, mat = sim.parts.reduction, sim.parts.material
    # points the probe did not find (NaN) are evaluated at rest (u, its gradient, Π = 0) and reported NaN
    ok = np.ones(len(probe.points), bool)
    for v, g in probed.values():
        ok &= ~np.isnan(v).any(axis=1) & ~np.isnan(g).any(axis=(1, 2))
    pts = SimpleNamespace(X=probe.points, values={k: np.nan_to_num(v) for k, (v, g) in probed.items()},
                          grads={k: np.nan_to_num(g) for k, (v, g) in probed.items()})
    sig = red.stress_at(mat, pts, internal)
    out = sig[:, 0, 0]
    out[~ok] = np.nan
    return out
