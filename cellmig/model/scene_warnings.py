"""Settings that silently do nothing, or a substrate the monolayer outgrows: warnings.

Each warning is logged, kept in `Simulation.warnings`, written to run.json and to a sweep's
summary.csv. `at_start` looks at the scene before the first step; `during_run` at the
current state after each step (each kind of warning is given once per run). Both are
collective: every rank calls them and every rank gets the same answer.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

AXES = "xyz"


def _file_of(substrate) -> str:
    import os
    f = getattr(substrate, "file", None)
    return f"{type(substrate).type_name} substrate {os.path.basename(f)}" if f else f"{type(substrate).type_name} substrate"


def _span(lo, hi) -> str:
    return f"[{lo:.4g}, {hi:.4g}] um"


def _why_not_positive(substrate) -> str:
    """What E_s <= 0 means for this kind of substrate (each says it in its own words)."""
    name = type(substrate).type_name
    if name == "linear":
        return "the linear gradient has left its physical range (use clipped_linear for a gel with ends)"
    if name == "formula":
        return (f"the formula {getattr(substrate, 'expression', '')!r} is not positive where the monolayer has "
                "moved (it was checked > 0 on the reference domain only)")
    return f"the {name} substrate's stiffness is not positive there"


def at_start(sim) -> list[str]:
    out = []
    parts = sim.parts
    gamma = getattr(parts.flow, "gamma", None)
    if gamma and parts.substrate.is_uniform:
        out.append(f"gamma = {float(gamma):g} um/(kPa*s) has no effect: the substrate is uniform (no stiffness "
                   "gradient), so the durotactic term is left out")
    ext = parts.substrate.data_extent() if hasattr(parts.substrate, "data_extent") else {}
    lo, hi = sim.reference_box
    for axis, (a, b) in sorted(ext.items()):
        if axis >= sim.mesh.dim:
            continue
        if lo[axis] < a - 1e-9 * max(1.0, abs(a)) or hi[axis] > b + 1e-9 * max(1.0, abs(b)):
            out.append(f"{_file_of(parts.substrate)} covers {AXES[axis]} in {_span(a, b)} but the monolayer already "
                       f"spans {_span(lo[axis], hi[axis])}: beyond its ends E_s is held constant")
    return out


def during_run(sim, s, given: set) -> list[str]:
    """New warnings for the quadrature state s (current positions s.X + u)."""
    parts, comm = sim.parts, sim.comm
    if not sim.mechanics or parts.substrate.is_uniform:
        return []
    x = s.X + s.values["u"]
    out = []
    checks = []
    if "E_s<=0" not in given:
        E = parts.substrate.value(x)
        checks.append(("E_s<=0", bool(E.size and E.min() <= 0.0),
                       f"E_s <= 0 under the monolayer at t = {sim.t:g} s: {_why_not_positive(parts.substrate)}"))
    ext = parts.substrate.data_extent() if hasattr(parts.substrate, "data_extent") else {}
    for axis, (a, b) in sorted(ext.items()):
        key = f"beyond-data-{axis}"
        if key in given or axis >= x.shape[-1]:
            continue
        xa = x[..., axis]
        outside = bool(xa.size and (xa.min() < a or xa.max() > b))
        checks.append((key, outside, f"the monolayer reached beyond the {_file_of(parts.substrate)}, which covers "
                       f"{AXES[axis]} in {_span(a, b)}, at t = {sim.t:g} s: beyond its ends E_s is held constant"))
    if not checks:
        return []
    flags = np.array([float(c[1]) for c in checks])
    comm.Allreduce(MPI.IN_PLACE, flags, op=MPI.MAX)
    for (key, _, msg), f in zip(checks, flags):
        if f:
            given.add(key)
            out.append(msg)
    return out
