"""The choice: the cheapest discretisation that meets a target (docs/accuracy.md).

P2, graded BDF3 at a fixed step (fixed steps make the runs reproducible and the Richardson
premise hold), from an a-priori start (C_H, C_T), refined by the measured orders with the
error split between space and time where the modelled work of the run is least. `Choice`
holds the candidate; the caller estimates it (a round) and asks `settled`, then `advance`.
"""
from __future__ import annotations

import copy
import math

import numpy as np

from cellmig.accuracy.companions import DEFAULT_SAMPLES, two_per_interval
from cellmig.accuracy.orders import nominal_orders

CHOSEN_KEYS = ("discretisation.degree", "domain.cells", "domain.cell_size", "time.method", "time.order",
               "time.dt", "time.adaptive", "time.grading", "time.grading_span", "solver.update_tolerance")
# Newton stopped on its update (solver.update_tolerance, core/newton.py) at this fraction of
# the target: far below the smallest quantity's error, which the estimates difference
# (docs/accuracy.md, "Newton's tolerance")
NEWTON_FRACTION = 1e-4
# A-priori error constants of the chosen scheme on the paper's strips: e_h ≈ C_H (h/L)²,
# e_t ≈ C_T (dt/I)³ (h cell size, L the strip's length, dt the step, I the report
# interval). They pick the first candidate; every later one follows the scene's estimates.
C_H, C_T = 0.6, 0.06
# The a-priori time error at two steps per report interval, where C_T's cube is far off
# (docs/accuracy.md, "The a-priori start")
E_T_TWO_STEPS = 2e-3
STEP_OVERHEAD_UNKNOWNS = 4400    # a step's fixed work in unknowns' worth (1D; benchmarks/studies/step_cost.py)
SAFETY = 0.7                     # the first candidate aims at 0.7 of the target, later ones at 0.8 of it
DEFAULT_SCENE_TARGET = 1e-3      # the accuracy of `cellmig run` without a config (docs/accuracy.md)


def divides(t_sample: float, dt: float) -> float:
    """The largest step ≤ dt that divides the report interval into 2 steps or a multiple of
    4 (the steps land on the report times, and so do the time companions': dt/2 and 2 dt at
    2 steps, 2 dt and 4 dt at 4 or more)."""
    if dt >= t_sample / 2.0 * (1.0 - 1e-9):
        return t_sample / 2.0
    m = 4 * max(1, math.ceil(t_sample / dt / 4 - 1e-9))
    return t_sample / m


def grading_span(dt: float, interval: float) -> float:
    """The graded start: whole report intervals, long enough that the coarsest time
    companion (4 dt; 2 dt at two steps per interval) still takes ≥ 8 graded steps (γ = 2:
    span ≥ 4 × its step; BDF3 fails a start of 4 graded steps on the strip)."""
    coarsest = (2.0 if two_per_interval(dt, interval) else 4.0) * dt
    return interval * max(1, math.ceil(4.0 * coarsest / interval - 1e-9))


def modelled_work(n: int, h: float, t_end: float, interval: float, unknowns_per_cell: int, graded: bool) -> float:
    """The modelled work of a run, in unknown-steps: (unknowns + a step's overhead) × steps,
    the graded start's extra steps (γ = 2: one per uniform step of its span) included."""
    steps = t_end / h + (grading_span(h, interval) / h if graded else 0.0)
    return (n * unknowns_per_cell + STEP_OVERHEAD_UNKNOWNS) * steps


def cheapest(target, e_h, p, e_t, q, cells, dt, free_mesh, free_dt, interval, t_end, unknowns_per_cell,
             graded=True, e_t_at=None):
    """The (cells, dt) of least modelled work whose modelled error e_h (cells₀/cells)ᵖ +
    e_t (dt/dt₀)ᑫ is ≤ target (the current one where nothing fits); `e_t_at`: time errors
    that replace the model's at the steps it names."""
    best = None
    e_t_at = e_t_at or {}
    ns = sorted({4 * max(4, round(cells * 2 ** (k / 4.0) / 4)) for k in range(-16, 25)}) if free_mesh else [cells]
    ks = sorted({divides(interval, interval / (2 ** (k / 4.0))) for k in range(4, 49)}) if free_dt else [dt]
    for n in ns:
        eh = e_h * (cells / n) ** p
        if eh >= target:
            continue
        for h in ks:
            if eh + e_t_at.get(h, e_t * (h / dt) ** q) > target:
                continue
            work = modelled_work(n, h, t_end, interval, unknowns_per_cell, graded)
            if best is None or work < best[0]:
                best = (work, n, h)
    return (cells, dt) if best is None else best[1:]


def order_of(est: dict, part: str, lo: float, hi: float, nominal) -> float:
    """The observed order of the quantity with the largest error of that part: the one the
    refinement must bring down (clamped to [lo, hi]); the `nominal` order (a number, or one
    per quantity) where that quantity's triple is outside the asymptotic range."""
    q = est["quantities"]
    worst = max(q, key=lambda k: np.nan_to_num(q[k][part], nan=-1.0))
    if not est.get("part_asymptotic", {}).get(part, {}).get(worst, True):
        return float(nominal[worst] if isinstance(nominal, dict) else nominal)
    v = est[part + "_order"][worst]
    return float(min(max(v, lo), hi)) if np.isfinite(v) else lo


def given_keys(data: dict) -> set:
    """The discretisation keys a user wrote (in the file or with --set)."""
    out = set()
    for key in CHOSEN_KEYS:
        sec, name = key.split(".")
        if isinstance(data.get(sec), dict) and name in data[sec]:
            out.add(key)
    return out


class Choice:
    """The candidate discretisation of `cfg` for `target`, keeping every key in `given`;
    `cfg` is the current candidate (the first: the a-priori start)."""

    def __init__(self, cfg: dict, target: float, given: set, samples: int = DEFAULT_SAMPLES):
        cfg = copy.deepcopy(cfg)
        self.cfg, self.target = cfg, target
        self.interval = float(cfg["time"]["end"]) / samples
        dom, disc, tc = cfg["domain"], cfg.setdefault("discretisation", {}), cfg["time"]
        if "discretisation.degree" not in given:
            disc["degree"] = 2
        if "time.method" not in given:
            tc["method"] = "bdf"
            if "time.order" not in given:
                tc["order"] = 3
        if "time.adaptive" not in given:
            tc["adaptive"] = False
        if "time.grading" not in given and not tc["adaptive"]:
            tc["grading"] = 2.0
        if "solver.update_tolerance" not in given and tc["method"] == "bdf" and not tc["adaptive"]:
            cfg.setdefault("solver", {})["update_tolerance"] = NEWTON_FRACTION * target
        # the mesh is chosen where it is one count of cells along a line (an interval)
        self.free_mesh = "domain.cells" not in given and isinstance(dom.get("cells"), int)
        self.free_dt = "time.dt" not in given
        self.graded = float(tc["grading"] or 1.0) > 1.0 and "time.grading_span" not in given
        self.p_nominal, self.q0 = nominal_orders(cfg)     # the scheme's: the rounds change cells and dt only
        self._start(float(dom.get("length", 500.0)))

    def _start(self, length: float) -> None:
        """The a-priori candidate: the cheapest the constants say meets SAFETY × target."""
        dom, disc, tc = self.cfg["domain"], self.cfg["discretisation"], self.cfg["time"]
        p0 = 2.0
        cells0 = dom["cells"] if not self.free_mesh else 16
        dt0 = tc["dt"] if not self.free_dt else divides(self.interval, self.interval / 16)
        e_h0 = C_H * (length / cells0 / length) ** p0
        e_t0 = C_T * (dt0 / self.interval) ** self.q0
        at_two_steps = {self.interval / 2.0: E_T_TWO_STEPS} if self.graded and disc["degree"] == 2 and \
            tc["method"] == "bdf" and tc["order"] == 3 and not tc["adaptive"] else None
        self._take(*cheapest(SAFETY * self.target, e_h0, p0, e_t0, self.q0, cells0, dt0, self.free_mesh,
                             self.free_dt, self.interval, float(tc["end"]), 4, self.graded, e_t_at=at_two_steps))

    def _take(self, n, h) -> None:
        """The chosen cells and step into the config (what it left free), and the graded span."""
        dom, tc = self.cfg["domain"], self.cfg["time"]
        if self.free_mesh:
            dom["cells"] = n
        if self.free_dt:
            tc["dt"] = h
        if self.graded:
            tc["grading_span"] = grading_span(tc["dt"], self.interval)

    def round_record(self, est: dict, seconds: float) -> dict:
        """What run.json keeps of a round."""
        return {"cells": copy.deepcopy(self.cfg["domain"].get("cells")), "dt": self.cfg["time"]["dt"],
                "degree": self.cfg["discretisation"].get("degree"), "space": est["space"], "time": est["time"],
                "largest_bound": est["largest_bound"], "seconds": seconds}

    def round_line(self, k: int, est: dict) -> str:
        return (f"accuracy: round {k + 1}: cells {self.cfg['domain'].get('cells')}, dt {self.cfg['time']['dt']:.4g} s: "
                f"estimated error {est['largest_bound']:.2e} (space and time parts added; largest space "
                f"{est['space']:.2e}, time {est['time']:.2e}), target {self.target:.1e}")

    def settled(self, est: dict) -> bool:
        """Whether the candidate's round ends the choice: it meets the target, or what is
        left to refine was given by the user."""
        return est["largest_bound"] <= self.target or not (self.free_mesh or self.free_dt)

    def advance(self, est: dict) -> None:
        """The next candidate, from the round's estimate of this one."""
        tc = self.cfg["time"]
        # (the fallback: the a-priori model's order, at most the quantity's own: 1 for P1's σ_xx)
        p = order_of(est, "space", 1.0, max(self.p_nominal.values()),
                     {name: min(2.0, v) for name, v in self.p_nominal.items()})
        q = order_of(est, "time", 0.5, self.q0, self.q0)
        e_h = est["space"] if np.isfinite(est["space"]) else 0.0
        e_t = est["time"] if np.isfinite(est["time"]) else 0.0
        cells = self.cfg["domain"].get("cells")
        n, h = cheapest(0.8 * self.target, e_h, p, e_t, q, cells, tc["dt"], self.free_mesh, self.free_dt,
                        self.interval, float(tc["end"]), 4, self.graded)
        # never coarser than what missed the target
        n = max(n, cells) if self.free_mesh else cells
        h = min(h, tc["dt"]) if self.free_dt else tc["dt"]
        if (n, h) == (cells, tc["dt"]):
            # the model sees nothing to gain: refine what carries the larger error
            if self.free_mesh and (e_h >= e_t or not self.free_dt):
                n = 4 * math.ceil(cells * 1.5 / 4)
            elif self.free_dt:
                h = divides(self.interval, tc["dt"] / 1.5)
        self._take(n, h)


def target_of(cfg: dict) -> float | None:
    """The accuracy target of a run (None: none asked for)."""
    return (cfg.get("accuracy") or {}).get("target")


def estimate_requested(cfg: dict) -> bool:
    """Whether a run of `cfg` gets its error estimated: asked for, or by default where the
    companions are cheap (reductions reported along one axis: the strip) or with a target."""
    asked = (cfg.get("accuracy") or {}).get("estimate")
    if asked is None:
        from cellmig.registries import REDUCTIONS
        red = REDUCTIONS.get(cfg["model"]["reduction"]["type"])
        asked = target_of(cfg) is not None or len(getattr(red, "summary_axes", "xy")) == 1
    return bool(asked) and cfg["model"]["mechanics"]


def described(cfg: dict) -> str:
    d, t = cfg["domain"], cfg["time"]
    step = "adaptive" if t["adaptive"] else f"dt = {t['dt']:.4g} s"
    scheme = t["method"] + (str(t["order"]) if t["method"] == "bdf" else "")
    return f"P{cfg['discretisation']['degree']}, {d.get('cells', d.get('cell_size'))} cells, {scheme}, {step}"
