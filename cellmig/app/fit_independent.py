"""A fit's independent evaluations, on the executor (cellmig/app/executor.py):

- `gradient_check`: the forward sensitivities at a point against central differences of
  whole runs (θ_k ± h_k, 2 runs per parameter, all independent);
- `multi_start`: least-squares fits from several starting points (the user's start and
  points spread over the bounds), the one with the least χ² kept.

Both go through `executor.map_points`, so `-j N` spreads them over N local processes and
`python -m mpi4py.futures -m cellmig fit ...` over an MPI pool; each evaluation then runs
on one process (`executor.own_comm`). The functions given to the executor are module-level
and take plain data (picklable)."""
from __future__ import annotations

import math

import numpy as np

RELATIVE_STEP = 1e-4      # central differences: truncation ~h², round-off ~ Newton tol / h


def _prepare(cfg):
    from cellmig.app.executor import prepare_point
    return prepare_point(cfg)


def _observe(task):
    """Observations of one plain run: (cfg, keys, values, times, columns, profile_x)."""
    cfg, keys, values, times, columns, profile_x = task
    from cellmig.fit.sensitivity import run_observations
    return run_observations(cfg, keys, values, times, columns, comm=_prepare(cfg), profile_x=profile_x)


def _fit_from(task):
    """One least-squares fit from x0: (cfg, free, obs, x0, max_evaluations) -> its record."""
    cfg, free, obs, x0, max_evaluations = task
    from cellmig.fit.fitting import fit
    return fit(cfg, free, obs, comm=_prepare(cfg), max_evaluations=max_evaluations, x0=x0)


def gradient_check(cfg, free, obs, theta, jobs: int = 1, comm=None, petsc_options=()) -> dict:
    """Largest relative difference, per parameter, between the sensitivities at θ and
    central differences of whole runs, relative to the largest sensitivity of that
    parameter over the observations."""
    from cellmig.app import executor
    from cellmig.fit.sensitivity import run_with_sensitivities
    keys = [p.key for p in free]
    theta = np.asarray(theta, float)
    _, ders, _ = run_with_sensitivities(cfg, keys, theta, obs.times, obs.columns, [p.scale for p in free],
                                        comm or executor.own_comm(), obs.profile_x)
    steps = [RELATIVE_STEP * max(abs(t), p.scale) for p, t in zip(free, theta)]
    tasks = []
    for k, h in enumerate(steps):
        for sign in (1.0, -1.0):
            v = theta.copy()
            v[k] += sign * h
            tasks.append((cfg, keys, v, obs.times, obs.columns, obs.profile_x))
    outs = executor.map_points(_observe, tasks, jobs=jobs, petsc_options=petsc_options)
    failed = [o.error for o in outs if not o.ok]
    if failed:
        return {"ok": False, "error": failed[0]}
    out = {"ok": True, "relative_step": RELATIVE_STEP, "runs": len(tasks), "parameters": {}}
    mask = obs.mask
    for k, (p, h) in enumerate(zip(free, steps)):
        fd = (np.asarray(outs[2 * k].value) - np.asarray(outs[2 * k + 1].value)) / (2 * h)
        s = ders[:, :, k] if ders.ndim == 3 else ders[..., k]
        ref = float(np.max(np.abs(s[mask]))) if mask.any() else 0.0
        diff = float(np.max(np.abs((fd - s)[mask]))) if mask.any() else 0.0
        out["parameters"][p.key] = {"max_relative_difference": diff / ref if ref > 0 else diff, "step": h}
    out["largest"] = max(v["max_relative_difference"] for v in out["parameters"].values())
    return out


def starting_points(free, starts: int) -> list[np.ndarray]:
    """The user's start, then points spread over the bounds (in the optimiser's variables:
    log θ for parameters fitted in log), a van der Corput sequence per dimension with its
    own base, kept strictly inside."""
    x0 = np.array([p.to_x(p.start) for p in free])
    pts = [x0]
    bases = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29]
    for j in range(1, starts):
        x = x0.copy()
        for d, p in enumerate(free):
            lo, hi = p.x_bounds()
            if not (math.isfinite(lo) and math.isfinite(hi)):
                # an open side: a decade (log) or a factor 3 around the start
                span = 1.0 if p.log else 2.0
                lo, hi = (x0[d] - span, x0[d] + span) if not math.isfinite(lo) and not math.isfinite(hi) else \
                    ((x0[d] - span, hi) if not math.isfinite(lo) else (lo, x0[d] + span))
            # from the sequence's second point: its first, ½, is the middle a start often is
            f, b, n, r = 0.0, bases[d % len(bases)], j + 1, 1.0
            while n:
                r /= b
                f += r * (n % b)
                n //= b
            x[d] = lo + (hi - lo) * (0.02 + 0.96 * f)
        pts.append(x)
    return pts


def multi_start(cfg, free, obs, starts: int, jobs: int = 1, max_evaluations: int = 40, petsc_options=(),
                on_start=None):
    """(best record, [per start: start θ, χ², values, runs, status]); `on_start(row)` is
    called with each start's row as it ends (a fit's progress record)."""
    from cellmig.app import executor
    tasks = [(cfg, free, obs, x0, max_evaluations) for x0 in starting_points(free, starts)]

    def row(o):
        start = {p.key: p.to_theta(float(x)) for p, x in zip(free, tasks[o.index][3])}
        if not o.ok:
            return {"start": start, "error": o.error}
        rec = o.value
        return {"start": start, "chi2": rec["chi2"], "runs": rec["model_runs"],
                "values": {k: v["value"] for k, v in rec["parameters"].items()}, "success": rec["optimiser"]["success"]}
    outs = executor.map_points(_fit_from, tasks, jobs=jobs, petsc_options=petsc_options,
                               on_done=(lambda o: on_start(row(o))) if on_start else None)
    table = []
    best = None
    for o in outs:
        table.append(row(o))
        if not o.ok:
            continue
        rec = o.value
        if best is None or rec["chi2"] < best["chi2"]:
            best = rec
    if best is None:
        raise RuntimeError("every start failed: " + "; ".join(t["error"] for t in table))
    best = dict(best)
    best["model_runs"] = sum(t.get("runs", 0) for t in table)
    best["seconds_all_starts"] = sum(o.seconds for o in outs)
    return best, table
