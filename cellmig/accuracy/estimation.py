"""The estimate: a pure function of the sampled runs of a Plan (docs/accuracy.md).

`runs` maps companion_key → a sampled run, or a `Failed` (a companion run that failed);
`main` is the run itself, sampled (None in a choice's round: the time part is then
predicted from the 2 dt and 4 dt companions). What to run first: `missing`, then, where
`finer_time` says so, the plan's dt/2 companion.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellmig.accuracy.companions import Plan, companion_key
from cellmig.accuracy.orders import (QUANTITIES, ROUNDOFF, common_order, deviation, extrapolated, measure,
                                         nominal_orders, scales)


@dataclass(frozen=True)
class Failed:
    """A companion run that failed (its StepFailure's message)."""
    reason: str


def missing(plan: Plan, runs: dict, predict: bool) -> list[dict]:
    """The companions the estimate needs that `runs` lacks, in the plan's order."""
    return [c for c in plan.companions(with_run=predict and plan.two_steps) if companion_key(c) not in runs]


def _members(plan: Plan, triple: tuple, runs: dict, main: dict | None, predicted: bool):
    """(finest, middle, coarse) samples of a triple, or the reason it is not estimated;
    `predicted`: the finest is the run, not yet made (None)."""
    found = []
    for k in (1, 2, 0):
        c = triple[k]
        if plan.is_run(c) and (main is not None or predicted):
            found.append(main)
            continue
        found.append(runs[companion_key(c)])
        if isinstance(found[-1], Failed):
            return None, f"a companion run failed ({found[-1].reason})"
    qm, qc, qf = found
    return (qf, qm, qc), None


def _scales(plan: Plan, runs: dict, main: dict | None) -> dict | None:
    """The run's own magnitudes (in a round: the 2 dt companion's, unless the run itself
    was made as a companion)."""
    own = main if main is not None else runs.get(plan.key) if plan.two_steps else None
    if own is None:
        own = runs.get(companion_key(plan.time[2] if plan.two_steps else plan.time[1]))
    return None if own is None or isinstance(own, Failed) else scales(own)


def _triple_part(members, o_max: dict, sc: dict, middle: bool, order: float | None):
    qf, qm, qc = members
    vf, vc = deviation(qf, qm), deviation(qm, qc)
    return {q: extrapolated(q, vf[q], vc[q], sc[q], 0.5, o_max[q], middle, order) for q in QUANTITIES}


def _unestimated(triple: tuple, middle: bool) -> str | None:
    if any(c is None for c in triple):
        return "cannot be " + ("refined and coarsened by 2" if middle else "coarsened twice by 2")
    return None


def _time_part(plan: Plan, runs: dict, main: dict | None, sc: dict | None, q_max: float):
    """(part or None, facts, why not): the time part from its triple, or predicted
    −(Q₂ − Q₄) / ((2^q − 1) 2^q) without the run."""
    why = _unestimated(plan.time, plan.two_steps)
    if why is not None:
        return None, {}, why
    members, why = _members(plan, plan.time, runs, main, main is None and not plan.two_steps)
    if members is None:
        return None, {}, why
    qf, qm, qc = members
    if qf is None:
        v24 = deviation(qm, qc)
        return {q: (-v24[q] / ((2.0 ** q_max - 1.0) * 2.0 ** q_max), q_max, True) for q in QUANTITIES}, {}, None
    order = common_order(deviation(qf, qm), deviation(qm, qc), sc)
    return (_triple_part(members, dict.fromkeys(QUANTITIES, q_max), sc, plan.two_steps, order),
            {"time_order_common": order, "time_refined": plan.two_steps}, None)


def needs_finer(part: dict, sc: dict, target: float | None) -> bool:
    """Whether a part's triple left a quantity outside the asymptotic range where its error
    matters: above 1/10 of the target, or without a target, of the part's largest."""
    sizes = {q: measure(q, E, sc[q]) for q, (E, _, _) in part.items()}
    floor = 0.1 * (target if target is not None else max(sizes.values(), default=0.0))
    return any(not asymptotic and sizes[q] >= floor and sizes[q] > ROUNDOFF
               for q, (_, _, asymptotic) in part.items())


def finer_time(plan: Plan, runs: dict, main: dict | None, target: float | None) -> bool:
    """Whether the time part is to come from (dt/2, dt, 2 dt): the coarse time triple of a
    made run is pre-asymptotic where it matters (`needs_finer`)."""
    if main is None or plan.two_steps:
        return False
    sc = _scales(plan, runs, main)
    part, _, _ = _time_part(plan, runs, main, sc, nominal_orders(plan.cfg)[1])
    return part is not None and needs_finer(part, sc, target)


def _finer_part(plan: Plan, runs: dict, main: dict, sc: dict, q_max: float):
    half = runs[companion_key(plan.half)]
    if isinstance(half, Failed):
        return None, {}, f"the time error is from the coarse companions: the dt/2 companion failed ({half.reason})"
    qm = runs[companion_key(plan.time[1])]
    order = common_order(deviation(half, main), deviation(main, qm), sc)
    return (_triple_part((half, main, qm), dict.fromkeys(QUANTITIES, q_max), sc, True, order),
            {"time_order_common": order, "time_refined": True}, None)


def _space_part(plan: Plan, runs: dict, main: dict | None, sc: dict | None, p_max: dict):
    why = _unestimated(plan.space, plan.refines)
    if why is not None:
        return None, why
    members, why = _members(plan, plan.space, runs, main, False)
    if members is None:
        return None, why
    return _triple_part(members, p_max, sc, plan.refines, None), None


def _largest(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return max(finite) if finite else float("nan")


def _quantity(q: str, space: dict | None, time: dict | None, sc: dict | None) -> dict:
    """One quantity's parts, their signed sum at each report time (total) and the sum of
    their sizes (bound: what the choice aims at, as a cancellation between the parts of one
    discretisation need not hold for the next)."""
    E_h = space[q][0] if space else None
    E_t = time[q][0] if time else None
    e_h = measure(q, E_h, sc[q]) if E_h is not None else float("nan")
    e_t = measure(q, E_t, sc[q]) if E_t is not None else float("nan")
    if E_h is None and E_t is None:
        total = float("nan")
    elif E_h is None or E_t is None:
        total = e_t if E_h is None else e_h
    else:
        n = min(len(E_h), len(E_t))
        total = measure(q, E_h[:n] + E_t[:n], sc[q])
    return {"space": e_h, "time": e_t, "total": total,
            "bound": float(np.nansum([e_h, e_t])) if np.isfinite(total) else float("nan")}


def estimate(plan: Plan, runs: dict, main: dict | None = None, finer: bool = False) -> dict:
    """The estimated relative error of each reported quantity of the run `plan.cfg`, split
    into space and time parts (docs/accuracy.md). `runs` must hold what `missing` named,
    and the plan's dt/2 companion where `finer` (what `finer_time` said)."""
    p_max, q_max = nominal_orders(plan.cfg)
    sc = _scales(plan, runs, main)
    notes = []
    time, facts, why = _time_part(plan, runs, main, sc, q_max)
    if why is not None:
        notes.append(f"the time error is not estimated: {why}")
    elif finer:
        refined, refined_facts, why = _finer_part(plan, runs, main, sc, q_max)
        if why is not None:
            notes.append(why)
        else:
            time, facts = refined, refined_facts
    space, why = _space_part(plan, runs, main, sc, p_max)
    if why is not None:
        notes.append(f"the space error is not estimated: {why}")
    quantities = {q: _quantity(q, space, time, sc) for q in QUANTITIES}
    part_asymptotic = {name: {q: bool(p is None or p[q][2]) for q in QUANTITIES}
                       for name, p in (("space", space), ("time", time))}
    return {"quantities": quantities,
            "space_order": {q: space[q][1] if space else float("nan") for q in QUANTITIES},
            "time_order": {q: time[q][1] if time else float("nan") for q in QUANTITIES},
            "asymptotic": {q: part_asymptotic["space"][q] and part_asymptotic["time"][q] for q in QUANTITIES},
            "part_asymptotic": part_asymptotic, **facts,
            "largest": _largest(v["total"] for v in quantities.values()),
            "largest_bound": _largest(v["bound"] for v in quantities.values()),
            "space": _largest(v["space"] for v in quantities.values()),
            "time": _largest(v["time"] for v in quantities.values()),
            "notes": notes}
