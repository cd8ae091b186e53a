"""The error of what a run reports, estimated; and the discretisation that meets a target.

What a run reports over time (history.csv) and at the end (profile.csv) is compared with
companion runs of the same scene: the time step coarsened by 2 and 4 (same mesh; refined
by 2 instead where those are pre-asymptotic, or where the run takes two steps per report
interval), and, at 2 dt (at dt for two steps per interval), the mesh refined and coarsened
by 2 on an interval, coarsened by 2 and 4 elsewhere (`estimate`). From each triple
Q_f, Q_m, Q_c (fine, middle, coarse) the observed order p follows, and Richardson's
estimate of the signed error at each report time (profile point),

    E_f ≈ −(Q_f − Q_m) / (2ᵖ − 1),   E_m = 2ᵖ E_f,   p = log₂(‖Q_m − Q_c‖ / ‖Q_f − Q_m‖),

separately for space and for time, per reported quantity (in time with one order for all
quantities, their median). The reported error is the size
of E_space + E_time: the parts are added with their signs, time by time, because they
often have opposite signs (on the strips their sum is up to 5× smaller than the sum of
their sizes); `bound`, the sum of the sizes, is what `choose` aims at. The observed order
is used rather than the scheme's nominal one because the scenes do not show the nominal
order: fixed-step BDF2 converges like dt^1.5 at 8 h (measured on gradient_i.yaml), the
price of the polarisation jump at the leading edges at t = 0, whose boundary layer grows
like √(κ t). Why companion runs and not a residual estimator: the quantities users read
(edge positions, σ_xx max, the final profile) are functionals whose error a residual
estimator bounds only up to unknown constants, while the observed-order extrapolation
gives the number itself and checks its own premise (the ratio of differences, reported as
the observed order). The estimates are returned with the companions' wall time so that
the cost is visible.

Relative errors: edges and centroid against the largest edge displacement of the run,
σ_xx max against its largest magnitude, the final profiles (σ_xx and u_x along the
midline) as a root mean square over the profile's points against their largest
magnitude (σ_xx of a P1 run jumps at cell faces: a maximum over points would measure
where the sample points fall, not the error).

`choose` picks the cheapest discretisation that meets a target: P2, graded BDF3 at a fixed step
(fixed steps make the runs reproducible and the Richardson premise hold), refined from
a coarse start by the measured orders with the error split between space and time where
the cost N·S of N unknowns and S steps is least (e_h : e_t = q : p).
"""
from __future__ import annotations

import copy
import math
import statistics
import time

import numpy as np

from cellmig.app import companions

SERIES = ("disp_left", "disp_right", "centroid", "sigma_xx_max")
PROFILES = ("profile_sigma_xx", "profile_u_x")
QUANTITIES = SERIES + PROFILES
DEFAULT_SCENE_TARGET = 1e-3  # the accuracy of `cellmig run` without a config (docs/accuracy.md)
DEFAULT_SAMPLES = 8          # report times k·t_end/8 (hourly over the paper's 8 h)
ROUNDOFF = 1e-11             # relative differences below this are round-off, not error


# -- one run, sampled ------------------------------------------------------------------
class RunSampler:
    """The reported quantities of a run at the report times k·t_end/samples and its final
    midline profile, taken from the run as it steps (an on_step hook): the run with outputs
    is then also the estimate's main run, which needs no second time. `result` is None
    when the run's steps did not land on every report time (a step that does not divide
    the report interval, a restarted run): the estimate then samples a run of its own."""
    def __init__(self, sim, t_end: float, samples: int = DEFAULT_SAMPLES):
        self.t_end = float(t_end)
        self.marks = [self.t_end * k / samples for k in range(1, samples + 1)]
        self.rows = []
        self.fresh = sim.step == 0
        lo, hi = sim.reference_box
        self.lo, self.hi, self.c0 = lo[0], hi[0], 0.5 * (lo[0] + hi[0])

    def take(self, s, step, t, *_):
        if self.fresh and any(abs(t - m) <= 1e-9 * self.t_end for m in self.marks):
            sm = s.summary()
            self.rows.append([t, sm["x_min"] - self.lo, sm["x_max"] - self.hi, sm["x_centroid"] - self.c0,
                              sm["sigma_xx_max"]])

    def result(self, sim, comm, wall: float, steps: int, profile_points: int = 201) -> dict | None:
        if not self.fresh or len(self.rows) != len(self.marks):
            return None
        from cellmig.model import diagnostics
        prof = diagnostics.profile(sim, sim.local_solution(), points=comparison_points(sim, profile_points))
        prof = comm.bcast(None if prof is None else np.asarray(prof), root=0)
        r = np.asarray(self.rows, float)
        out = {"t": r[:, 0], "wall": wall, "unknowns": sim.layout.nglobal, "steps": steps}
        for k, name in enumerate(SERIES):
            out[name] = r[:, k + 1]
        out["profile_X"] = prof[:, 1]
        out["profile_sigma_xx"] = prof[:, 2]
        out["profile_u_x"] = prof[:, 4]
        return out


def sample(cfg: dict, comm, samples: int = DEFAULT_SAMPLES, profile_points: int = 201) -> dict:
    """Run the scene without outputs; the reported quantities at the report times and the
    final midline profile (on every rank: gathered from rank 0)."""
    from cellmig.model.simulation import Simulation
    cfg = copy.deepcopy(cfg)
    t_end = float(cfg["time"]["end"])
    sim = Simulation(cfg, None, comm)
    taker = RunSampler(sim, t_end, samples)
    t0 = time.perf_counter()
    try:
        info = sim.run(on_step=taker.take, stops=taker.marks[:-1])
        out = taker.result(sim, comm, 0.0, info["steps"], profile_points)
    finally:
        wall = time.perf_counter() - t0
        sim.destroy()
    out["wall"] = wall
    return out


def comparison_points(sim, n: int) -> np.ndarray:
    """Midline points at which every mesh of a comparison is sampled alike: an irrational
    offset keeps them off the nodes and faces of every mesh (σ_xx of P1 jumps there)."""
    from cellmig.physics.reductions import Reduction
    # the base class's midline (a reduction may sample its profile elsewhere, the strip at
    # its nodes), with x moved off every mesh's nodes
    P = Reduction.profile_points(sim.parts.reduction, sim.mesh, sim.layout, n)
    lo, hi = sim.reference_box
    phi = (3.0 - math.sqrt(5.0)) / 2.0
    P[:, 0] = lo[0] + (hi[0] - lo[0]) * (np.arange(n) + phi) / n
    return P


def scales(run: dict) -> dict:
    """What each quantity's error is relative to (see the module's docstring)."""
    disp = max(float(np.max(np.abs(run["disp_left"]))), float(np.max(np.abs(run["disp_right"]))))
    out = {"disp_left": disp, "disp_right": disp, "centroid": disp,
           "sigma_xx_max": float(np.max(np.abs(run["sigma_xx_max"]))),
           "profile_sigma_xx": float(np.max(np.abs(run["profile_sigma_xx"]))),
           "profile_u_x": float(np.max(np.abs(run["profile_u_x"])))}
    return {k: (v if v > 0 else 1.0) for k, v in out.items()}


def deviation(a: dict, b: dict) -> dict:
    """a − b of two sampled runs, per quantity: signed, at each report time for series and
    each midline point for profiles (the runs must be sampled alike)."""
    n = min(len(a["t"]), len(b["t"]))
    if n == 0 or not np.allclose(a["t"][:n], b["t"][:n], rtol=1e-9, atol=1e-9):
        raise ValueError("the runs were not sampled at the same times")
    if not np.allclose(a["profile_X"], b["profile_X"], rtol=0, atol=1e-9 * max(1.0, np.max(np.abs(a["profile_X"])))):
        raise ValueError("the profiles were not taken at the same points")
    out = {q: np.asarray(a[q][:n], float) - np.asarray(b[q][:n], float) for q in SERIES}
    out.update({q: np.asarray(a[q], float) - np.asarray(b[q], float) for q in PROFILES})
    return out


def measure(q: str, v: np.ndarray, scale: float) -> float:
    """The relative size of a signed deviation: the largest over the report times for
    series, the root mean square over the midline points for profiles."""
    if q in PROFILES:
        return float(np.sqrt(np.mean(np.square(v)))) / scale
    return float(np.max(np.abs(v))) / scale


def difference(a: dict, b: dict, scale: dict) -> dict:
    """Relative differences of two sampled runs, per quantity (`measure` of `deviation`)."""
    return {q: measure(q, v, scale[q]) for q, v in deviation(a, b).items()}


def richardson(d12: float, d24: float, p_min: float, p_max: float) -> tuple[float, float, bool]:
    """(estimated error of the finest, observed order, asymptotic?) from the differences of
    the finest and the next (d12) and of the next two (d24), each coarsened by 2."""
    if d12 <= ROUNDOFF:
        return d12, float("nan"), True
    ratio = d24 / d12
    if not np.isfinite(ratio) or ratio <= 2.0 ** p_min:
        # not (yet) converging at the rate of a consistent scheme: the honest estimate is
        # the difference itself scaled by the slowest order we accept
        p = p_min
        return d12 / (2.0 ** p - 1.0), math.log2(ratio) if ratio > 0 else float("nan"), False
    p = min(math.log2(ratio), p_max)
    # a ratio far above the scheme's order: the coarsest companion is pre-asymptotic
    return d12 / (2.0 ** p - 1.0), math.log2(ratio), math.log2(ratio) <= p_max + 1.0


def extrapolated(q: str, v_fine: np.ndarray, v_coarse: np.ndarray, scale: float, p_min: float,
                 p_max: float, middle: bool = False, order: float | None = None) -> tuple[np.ndarray, float, bool]:
    """The signed error (Q − Q_exact) at each report time (point) of the finest run of a
    triple, or of its `middle` one, from the deviations v_fine = Q_f − Q_m and v_coarse =
    Q_m − Q_c: Richardson's −v_fine/(2ᵖ − 1) for the finest, 2ᵖ times that for the middle,
    the order p taken from the measured sizes (`richardson`), or `order` where given and the
    quantity's own ratio is in the asymptotic range (else the fallback of `richardson`
    stands; both clamped to [p_min, p_max]). Signed, so that the space and time parts of a run add as they
    do in the run: where they have opposite signs, their sum is smaller than either
    (measured on the strips: up to 5× smaller than the sum of their sizes). Returns the
    error, the observed order and whether it is in the asymptotic range."""
    m_f, m_c = measure(q, v_fine, scale), measure(q, v_coarse, scale)
    e, p, asymptotic = richardson(m_f, m_c, p_min, p_max)
    if not m_f > 0:
        return np.zeros_like(v_fine), p, asymptotic
    r = e / m_f                      # 1/(2ᵖ − 1) of the order used
    if order is not None and asymptotic and m_f > ROUNDOFF:
        r = 1.0 / (2.0 ** min(max(order, p_min), p_max) - 1.0)
    return -v_fine * ((1.0 + r) if middle else r), p, asymptotic


def common_order(vf: dict, vc: dict, sc: dict) -> float | None:
    """The median of the quantities' observed orders in a triple (those above round-off):
    the order of one time scheme on one solution, of which each quantity's own ratio is a
    noisy sample at coarse steps (soft_fast at dt 900 s: 1.6–1.9 for five quantities, 3.25
    for σ_xx max, whose own order made its estimate 4× too small)."""
    ps = []
    for q in QUANTITIES:
        m_f, m_c = measure(q, vf[q], sc[q]), measure(q, vc[q], sc[q])
        if m_f > ROUNDOFF and m_c > 0:
            ps.append(math.log2(m_c / m_f))
    return float(statistics.median(ps)) if ps else None


# -- companions: the same scene, coarser -------------------------------------------------
def coarsened_space(cfg: dict, factor: float) -> dict | None:
    """The config on a mesh coarser by `factor` per axis (structured shapes: their `cells`;
    generated meshes: their `cell_size`; factor 0.5 refines); None when it cannot be
    coarsened (a mesh read from a file, an axis with fewer than 2 × factor cells)."""
    out = copy.deepcopy(cfg)
    dom = out["domain"]
    if dom.get("cells") is None and dom.get("cell_size") is not None:    # a generated (gmsh) mesh
        dom["cell_size"] = float(dom["cell_size"]) * factor
        return out
    cells = dom.get("cells")
    if cells is None:
        return None
    # a count that does not divide is rounded (250 → 125 → 62): the ratio of cell sizes is
    # then not exactly 2, an error of < 1 % in the estimate for ≥ 50 cells
    if isinstance(cells, list):
        # axes with one cell carry no variation (a strip as a rectangle): left as they are
        if all(c <= 1 for c in cells) or any(1 < c < 2 * factor for c in cells):
            return None
        dom["cells"] = [round(c / factor) if c > 1 else c for c in cells]
    else:
        if cells < 2 * factor:
            return None
        dom["cells"] = round(cells / factor)
    return out


def coarsened_time(cfg: dict, factor: int) -> dict:
    out = copy.deepcopy(cfg)
    t = out["time"]
    if t.get("adaptive"):
        # a looser tolerance: the adaptive runs' global error follows the tolerance
        t["rtol"] = float(t["rtol"]) * factor
        t["atol"] = float(t["atol"]) * factor
    t["dt"] = float(t["dt"]) * factor
    return out


def nominal_orders(cfg: dict) -> tuple[dict, float]:
    """The largest orders the extrapolation accepts, the schemes' own. In space: for the
    displacements (edges, centroid) degree + 1, and 2·degree on an interval, where the
    Galerkin solution's values at the nodes superconverge (the edges are nodes; measured
    on the strips with P2: 3.6–4.5); for σ_xx max (a stress, but taken at its peak)
    degree + 1 on an interval (measured 3.2–4.2 with P2), degree elsewhere; for the final profiles degree + 1 (u_x) and
    degree (σ_xx: a gradient, measured 2.0). In time the scheme's order. Observed orders
    above them come from pre-asymptotic coarse companions and would make the estimate
    optimistic (measured: σ_xx max on a 6-cell companion)."""
    deg = int(cfg.get("discretisation", {}).get("degree", 1))
    t = cfg["time"]
    q = {"beuler": 1, "bdf": int(t.get("order", 2)), "cn": 2, "theta": 2 if float(t.get("theta", 0.5)) == 0.5 else 1}
    line = _one_dimensional(cfg)
    nodal = 2 * deg if line else deg + 1
    space = {"disp_left": nodal, "disp_right": nodal, "centroid": nodal, "sigma_xx_max": deg + 1 if line else deg,
             "profile_sigma_xx": deg, "profile_u_x": deg + 1}
    return ({k: float(v) for k, v in space.items()}, float(q.get(t.get("method", "beuler"), 1)))


def _one_dimensional(cfg: dict) -> bool:
    """Whether the scene's domain is a line (its type's declared dimension: 1)."""
    from cellmig.registries import DOMAINS
    kind = cfg.get("domain", {}).get("type")
    return kind is not None and getattr(DOMAINS.get(kind), "dim", None) == 1


def _needs_finer(part: dict, sc: dict, target: float | None) -> bool:
    """Whether a part's coarse triple left a quantity outside the asymptotic range where its
    error matters: above 1/10 of the target, or without a target, of the part's largest."""
    sizes = {q: measure(q, E, sc[q]) for q, (E, _, _) in part.items()}
    floor = 0.1 * (target if target is not None else max(sizes.values(), default=0.0))
    return any(not asymptotic and sizes[q] >= floor and sizes[q] > ROUNDOFF
               for q, (_, _, asymptotic) in part.items())


def companion_key(cfg: dict) -> str:
    """What tells the companions of an estimate apart (the `runs` it fills are keyed by it)."""
    t = cfg["time"]
    return repr((cfg["domain"].get("cells"), cfg["domain"].get("cell_size"),
                 cfg.get("discretisation", {}).get("degree"), t.get("method"), t.get("order"), float(t["dt"]),
                 t.get("theta"), bool(t.get("adaptive")), t.get("rtol"), t.get("atol"), t.get("grading"),
                 t.get("grading_span")))


MAIN = "main"     # in a triple of runs: the run itself


def two_steps_per_interval(cfg: dict, samples: int = DEFAULT_SAMPLES) -> bool:
    """Whether the run takes two fixed steps per report interval: its 4 dt companion would
    not land on the report times, so the time triple is (dt/2, dt, 2 dt)."""
    t = cfg["time"]
    if t.get("adaptive"):
        return False
    return _two_per_interval(float(t["dt"]), float(t["end"]) / samples)


def _two_per_interval(dt: float, interval: float) -> bool:
    return abs(interval / dt - 2.0) < 1e-9


def companion_triples(cfg: dict, samples: int = DEFAULT_SAMPLES):
    """(time triple, space triple, refined?) of `estimate`, each triple finest first, MAIN
    for the run itself. Time: the step coarsened by 2 and 4 (MAIN, 2 dt, 4 dt); at two steps
    per report interval (dt/2, MAIN, 2 dt), which all land on the report times (measured on
    the strip at 16 cells, dt 1800 s: the time error from that triple within 10 % of the
    true one for every quantity). Space, at 2 dt (at 4 dt the companions can be 20× off): on
    an interval (h/2, h, 2h), whose finest pair brackets the run's own mesh (coarse
    companions of a coarse run are pre-asymptotic: stiff_slow at 32 cells, 16 and 8 cells
    below, showed order 2.5 where 4 holds, and an estimate 4× too large); elsewhere
    (h, 2h, 4h), as refining a 2D/3D mesh costs 4–8× the unknowns. A companion the
    discretisation cannot have is None."""
    t2 = coarsened_time(cfg, 2)
    two = two_steps_per_interval(cfg, samples)
    time_triple = (coarsened_time(cfg, 0.5), MAIN, t2) if two else (MAIN, t2, coarsened_time(cfg, 4))
    refine = _one_dimensional(cfg)
    # at two steps per interval the space companions step as the run does: at 2 dt they
    # would take one step per report interval (3600 s), where the estimate of 32 cells on
    # the strip came out 1.3e-2, against 2.3e-3 for 16 cells
    at, mid = (cfg, MAIN) if two else (t2, t2)
    space = ((coarsened_space(at, 0.5), mid, coarsened_space(at, 2)) if refine
             else (mid, coarsened_space(at, 2), coarsened_space(at, 4)))
    return time_triple, space, refine


def companion_list(cfg: dict, samples: int = DEFAULT_SAMPLES) -> list[dict]:
    """The companions `estimate` asks for first, once each, in the order it asks for them
    (the dt/2 companion it may add later is not among them, nor the run itself, which the
    rounds make as a companion at two steps per interval)."""
    time_triple, space, _ = companion_triples(cfg, samples)
    out = {}
    for c in time_triple[1:] + (time_triple[0],) + space[1:] + space[:1]:
        if c is not None and c is not MAIN:
            out.setdefault(companion_key(c), c)
    return list(out.values())


def estimate(cfg: dict, comm, main: dict | None = None, samples: int = DEFAULT_SAMPLES,
             runs: dict | None = None, predict: bool = False, target: float | None = None) -> dict:
    """The estimated relative error of each reported quantity of the run `cfg` (`main`:
    that run, sampled, if already made), split into space and time parts.

    Time: the run and its companions at 2 dt and 4 dt (same mesh), one order (the median of
    the quantities') for all; where that triple leaves a quantity that matters outside the
    asymptotic range (`_needs_finer`, `target`), (dt/2, dt, 2 dt) instead. Space, at 2 dt:
    on an interval the mesh refined and coarsened by 2 (the run's mesh in the middle),
    elsewhere coarsened by 2 and 4 (refining costs 4–8× there). With an error of the form
    A hᵖ + B dtᑫ, the differences between meshes are the same at 2 dt as at dt, and there
    the space companions take half the steps (in 1D the cost of a step is mostly its fixed
    overhead). Not at 4 dt: where the first steps' polarisation boundary layer, √(κ Δt), is
    finer than the mesh, the space error depends on the step, and at 4 dt the space part of
    stiff_slow (κ = 0.1 μm²/s, 40 cells, dt 450 s) came out 20× its true size (2 dt: 1.7×;
    benchmarks/accuracy_on_request.py). At two steps per report interval
    (`two_steps_per_interval`) the time triple is (dt/2, dt, 2 dt) and the space companions
    step at dt (`companion_triples`).

    `runs`: companions already run (a dict this fills, keyed by discretisation), so that
    the estimate after a chosen run reuses the choice's. `predict`: without the main run:
    the space part is the same (it does not need it), the time part is predicted from the
    2 dt and 4 dt companions, −(Q₂ − Q₄) / ((2^q − 1) 2^q) with q the scheme's order (what
    the choice aims at; the estimate after the run measures the order) — except at two steps
    per interval, where the run itself is made as the companion in the middle of both
    triples, and the estimate after the run takes it from `runs`."""
    t0 = time.perf_counter()
    runs = {} if runs is None else runs
    if main is None and not predict:
        # (a round at two steps per interval ran it as its middle companion)
        main = runs.get(companion_key(cfg)) or sample(cfg, comm, samples)
    p_max, q_max = nominal_orders(cfg)
    result = {"quantities": {}, "space_order": {}, "time_order": {}, "asymptotic": {}}
    parts = {}
    notes = []
    sc = None                            # what the errors are relative to: the run's own magnitudes
    from cellmig.core.timestepping import StepFailure

    pool = companions.pool(comm)

    def here(c, n):
        return sample(c, comm, n)

    failed = {}                          # a companion that failed fails again without a run

    def run(c):
        key = companion_key(c)
        if key in failed:
            raise failed[key]
        if key not in runs:
            try:
                runs[key] = pool.result(companions.key_of(c, samples), c, samples, here)
            except StepFailure as exc:
                failed[key] = exc
                raise
        return runs[key]
    time_triple, space, refine = companion_triples(cfg, samples)
    two = time_triple[1] is MAIN         # two steps per report interval: (dt/2, dt, 2 dt)
    t2 = time_triple[2] if two else time_triple[1]
    triples = {"time": (time_triple, two, dict.fromkeys(QUANTITIES, q_max)),
               "space": (space, refine, p_max)}
    # the companions in the order asked for below (the second core's worker takes the
    # last); at two steps per interval without the main run, the run itself first (it is
    # the middle of both triples)
    wanted = ([cfg] if two and main is None else []) + companion_list(cfg, samples)
    pool.prefetch([(companions.key_of(c, samples), c, samples) for c in wanted if companion_key(c) not in runs])

    def member(c, predicted):
        """A run of a triple: the run itself where it is MAIN (None where the time part is
        predicted from the coarse companions; made as a companion where it is a middle)."""
        if c is not MAIN:
            return run(c)
        if main is not None or predicted:
            return main
        return run(cfg)
    for part, (triple, middle, o_max) in triples.items():
        if any(c is None for c in triple):
            notes.append(f"the {part} error is not estimated: the discretisation cannot be "
                         + ("refined and coarsened by 2" if middle else "coarsened twice by 2"))
            parts[part] = None
            continue
        try:
            qm, qc = member(triple[1], False), member(triple[2], False)
            qf = member(triple[0], part == "time")
        except StepFailure as exc:       # collective: every rank fails the same companion step
            notes.append(f"the {part} error is not estimated: a companion run failed ({exc})")
            parts[part] = None
            continue
        # the run's own magnitudes (predicted: the 2 dt companion's, unless the run was made
        # as a companion)
        own = main if main is not None else (runs.get(companion_key(cfg)) if two else None)
        sc = sc or (scales(own) if own is not None else scales(run(t2)))
        if qf is None:                   # predicted: the time part without the main run
            v24 = deviation(qm, qc)
            # e₂ = −(Q₂ − Q₄)/(2^q − 1), and the main run's e₁ = e₂/2^q
            parts[part] = {q: (-v24[q] / ((2.0 ** o_max[q] - 1.0) * 2.0 ** o_max[q]), o_max[q], True)
                           for q in QUANTITIES}
            continue
        vf, vc = deviation(qf, qm), deviation(qm, qc)
        # time: one order for all quantities (common_order); space: each its own (the
        # nodes superconverge, a stress does not)
        order = common_order(vf, vc, sc) if part == "time" else None
        if part == "time":
            result["time_order_common"] = order
            result["time_refined"] = two
        parts[part] = {q: extrapolated(q, vf[q], vc[q], sc[q], 0.5, o_max[q], middle, order) for q in QUANTITIES}
        # (a decision on every rank alike: rank 0's, as the series are reduced sums)
        if part == "time" and not two and comm.bcast(_needs_finer(parts[part], sc, target), root=0):
            # the coarse time companions are pre-asymptotic where it matters: the triple
            # (dt/2, dt, 2 dt) instead (measured: soft_fast at dt 450 s, whose 1800 s companion
            # is no longer converging, estimated 12× its true time error from (dt, 2dt, 4dt))
            try:
                half = run(coarsened_time(cfg, 0.5))
            except StepFailure as exc:
                notes.append(f"the time error is from the coarse companions: the dt/2 companion failed ({exc})")
                continue
            vf, vc = deviation(half, main), deviation(main, qm)
            order = result["time_order_common"] = common_order(vf, vc, sc)
            result["time_refined"] = True
            parts[part] = {q: extrapolated(q, vf[q], vc[q], sc[q], 0.5, o_max[q], True, order) for q in QUANTITIES}
    for q in QUANTITIES:
        E_h = parts["space"][q][0] if parts["space"] else None
        E_t = parts["time"][q][0] if parts["time"] else None
        e_h = measure(q, E_h, sc[q]) if E_h is not None else float("nan")
        e_t = measure(q, E_t, sc[q]) if E_t is not None else float("nan")
        if E_h is None and E_t is None:
            total = float("nan")
        elif E_h is None or E_t is None:
            total = e_t if E_h is None else e_h
        else:
            n = min(len(E_h), len(E_t))
            total = measure(q, E_h[:n] + E_t[:n], sc[q])
        # total: the signed parts added at each report time (point); bound: their sizes
        # added, what the choice aims at (a cancellation between the parts of one
        # discretisation need not hold for the next)
        result["quantities"][q] = {"space": e_h, "time": e_t, "total": total,
                                   "bound": float(np.nansum([e_h, e_t])) if np.isfinite(total) else float("nan")}
        result["space_order"][q] = parts["space"][q][1] if parts["space"] else float("nan")
        result["time_order"][q] = parts["time"][q][1] if parts["time"] else float("nan")
        result["asymptotic"][q] = bool((parts["space"] is None or parts["space"][q][2])
                                       and (parts["time"] is None or parts["time"][q][2]))
        for part in ("space", "time"):
            result.setdefault("part_asymptotic", {}).setdefault(part, {})[q] = \
                bool(parts[part] is None or parts[part][q][2])
    tot = [v["total"] for v in result["quantities"].values() if np.isfinite(v["total"])]
    result["largest"] = max(tot) if tot else float("nan")
    bounds = [v["bound"] for v in result["quantities"].values() if np.isfinite(v["bound"])]
    result["largest_bound"] = max(bounds) if bounds else float("nan")
    result["space"] = max((v["space"] for v in result["quantities"].values() if np.isfinite(v["space"])), default=float("nan"))
    result["time"] = max((v["time"] for v in result["quantities"].values() if np.isfinite(v["time"])), default=float("nan"))
    result["notes"] = notes
    result["main_wall_seconds"] = main["wall"] if main is not None else float("nan")
    result["estimate_wall_seconds"] = time.perf_counter() - t0
    return result, main


# -- choosing a discretisation ----------------------------------------------------------
CHOSEN_KEYS = ("discretisation.degree", "domain.cells", "domain.cell_size", "time.method", "time.order",
               "time.dt", "time.adaptive", "time.grading", "time.grading_span", "solver.update_tolerance")
# Newton stopped on its update (solver.update_tolerance, core/newton.py) at this fraction of
# the target: its error is then about that fraction of each field's size (measured on the
# strip's chosen runs: 1e-4 moves the edges by ≈ 1e-4 of the displacement, 1e-8 by 5e-8),
# far below the smallest quantity's error (≥ T/250 in the chosen runs of
# benchmarks/accuracy_on_request.py), which the estimates difference. At 1 % of the target
# it cost the estimates their factor 3 (2026-12-14: 109/112 within 3×, 119/120 targets met):
# a chosen run's error is often far below its target (the 1e-2 run reaches 2e-4), and
# Newton's error was as large as the differences the estimates take. A run costs 0.55–0.65
# of SNES to 1e-10 (the strip's chosen discretisations, 2026-12-14: docs/accuracy.md).
NEWTON_FRACTION = 1e-4


def _divides(t_sample: float, dt: float) -> float:
    """The largest step ≤ dt that divides the report interval into 2 steps or a multiple of
    4 (the steps land on the report times, and so do the time companions': dt/2 and 2 dt at
    2 steps, 2 dt and 4 dt at 4 or more)."""
    if dt >= t_sample / 2.0 * (1.0 - 1e-9):
        return t_sample / 2.0
    m = 4 * max(1, math.ceil(t_sample / dt / 4 - 1e-9))
    return t_sample / m


# A-priori error constants, measured (estimates, not true errors) on the paper's strips
# with the chosen scheme (P2, BDF3, graded start γ = 2): e_h ≈ C_H (h/L)², e_t ≈ C_T (dt/I)³
# (h cell size, L the strip's length, dt the step, I the report interval). They pick the
# first discretisation tried; every later one follows the estimates of the scene itself.
C_H, C_T = 0.6, 0.06
# At two steps per report interval the time error is far below C_T's cube (the order is
# lower at coarse steps, and the constant set at fine ones): the rounds' estimates at 16 and
# 32 cells, dt 1800 s, are 0.76–1.3e-3 on the paper's strips, 1.8–7.6e-4 on stiff_slow
# (soft_fast: 8e-3–5e-2, whose rounds refine it); the a-priori start takes it as this, ~1.5×
# the paper's largest, so that a loose target starts there (1e-2: 16 cells at dt 1800 s, 26
# steps, where the cube would take dt 900 s, 50 steps)
E_T_TWO_STEPS = 2e-3
STEP_OVERHEAD_UNKNOWNS = 4400    # a step's fixed cost in unknowns' worth (1D, this machine: 1.5 ms + 0.35 µs/unknown; benchmarks/step_cost.py)
SAFETY = 0.7                     # the first try aims at 0.7 of the target, later ones at 0.8 of it


def grading_span(dt: float, interval: float) -> float:
    """The graded start: whole report intervals, long enough that the coarsest time
    companion (4 dt; 2 dt at two steps per interval) still takes ≥ 8 graded steps (γ = 2:
    span ≥ 4 × its step). BDF3 fails a start of 4 graded steps on the strip (steps 225,
    675, 1125 s over 1 h: the third fails at every cut); 6 and 8 pass (8 over 4 h at
    3600 s on 16 and 40 cells)."""
    coarsest = (2.0 if _two_per_interval(dt, interval) else 4.0) * dt
    return interval * max(1, math.ceil(4.0 * coarsest / interval - 1e-9))


def _cost(n: int, h: float, t_end: float, interval: float, unknowns_per_cell: int, graded: bool) -> float:
    """The modelled cost of a run: (unknowns + a step's overhead) × steps, the graded start's
    extra steps (γ = 2: one per uniform step of its span) included."""
    steps = t_end / h + (grading_span(h, interval) / h if graded else 0.0)
    return (n * unknowns_per_cell + STEP_OVERHEAD_UNKNOWNS) * steps


def _cheapest(target, e_h, p, e_t, q, cells, dt, free_mesh, free_dt, interval, t_end, unknowns_per_cell,
              graded=True, e_t_at=None):
    """The (cells, dt) of least cost (unknowns + overhead) × steps whose modelled error
    e_h (cells₀/cells)ᵖ + e_t (dt/dt₀)ᑫ is ≤ target (the current one where nothing fits);
    `e_t_at`: time errors that replace the model's at the steps it names."""
    best = None
    e_t_at = e_t_at or {}
    ns = sorted({4 * max(4, round(cells * 2 ** (k / 4.0) / 4)) for k in range(-16, 25)}) if free_mesh else [cells]
    ks = sorted({_divides(interval, interval / (2 ** (k / 4.0))) for k in range(4, 49)}) if free_dt else [dt]
    for n in ns:
        eh = e_h * (cells / n) ** p
        if eh >= target:
            continue
        for h in ks:
            if eh + e_t_at.get(h, e_t * (h / dt) ** q) > target:
                continue
            cost = _cost(n, h, t_end, interval, unknowns_per_cell, graded)
            if best is None or cost < best[0]:
                best = (cost, n, h)
    return (cells, dt) if best is None else best[1:]


def choose(cfg: dict, comm, target: float, given: set, samples: int = DEFAULT_SAMPLES,
           log=None, max_rounds: int = 6, runs: dict | None = None, final: bool = True) -> tuple[dict, dict, list]:
    """The cheapest discretisation of `cfg` that meets `target` (the rounds: the largest sum
    of the space and time parts' sizes, `largest_bound`), keeping every key in `given` as the user wrote it.
    Returns (config, its estimate, the rounds tried).

    The rounds run the companions only and predict the time part (see `estimate`; at two
    steps per report interval they make the run itself as a companion, or take it from
    `runs`: the speculative run); the main run is made at the end: here (`final`, or taken
    from `runs`), or by the caller as the run with outputs (at two steps per interval
    without speculation, a second time), whose estimate then reuses the companions in
    `runs`.

    The scheme: P2 and fixed-step BDF3 with a graded start (γ = 2 over the first report
    intervals, `grading_span`), Newton stopped on its update at NEWTON_FRACTION of the
    target: the jump of p at the leading edges at t = 0 costs uniform steps their order
    (BDF2 converges like dt^1.5 there); graded, BDF3 keeps order 3 (measured on the strip:
    edge error 9e-6 with 144 steps where uniform BDF2 has 1.5e-4 with 128). BDF4 fails
    its first graded steps (not zero-stable at those step ratios)."""
    cfg = copy.deepcopy(cfg)
    t_end = float(cfg["time"]["end"])
    interval = t_end / samples
    dom, disc, tc = cfg["domain"], cfg.setdefault("discretisation", {}), cfg["time"]
    if "discretisation.degree" not in given:
        disc["degree"] = 2
    if "time.method" not in given:
        tc["method"] = "bdf"
        if "time.order" not in given:
            tc["order"] = 3
    if "time.adaptive" not in given:
        tc["adaptive"] = False
    if "time.grading" not in given and not tc.get("adaptive"):
        tc["grading"] = 2.0
    if "solver.update_tolerance" not in given and tc["method"] == "bdf" and not tc.get("adaptive"):
        cfg.setdefault("solver", {})["update_tolerance"] = NEWTON_FRACTION * target
    # the mesh is chosen where it is one count of cells along a line (an interval)
    free_mesh = "domain.cells" not in given and isinstance(dom.get("cells"), int)
    free_dt = "time.dt" not in given
    length = float(dom.get("length", 500.0))
    # a-priori start: the cheapest discretisation the measured constants say meets half the target
    p_nominal, q0 = nominal_orders(cfg)     # the scheme's: the rounds change cells and dt only
    p0 = 2.0
    cells0 = dom["cells"] if not free_mesh else 16
    dt0 = tc["dt"] if not free_dt else _divides(interval, interval / 16)
    graded = float(tc.get("grading", 1.0) or 1.0) > 1.0 and "time.grading_span" not in given
    e_h0 = C_H * (length / cells0 / length) ** p0
    e_t0 = C_T * (dt0 / interval) ** q0

    def take(n, h):
        """The chosen cells and step into the config (what it left free), and the graded span."""
        if free_mesh:
            dom["cells"] = n
        if free_dt:
            tc["dt"] = h
        if graded:
            tc["grading_span"] = grading_span(tc["dt"], interval)

    two = {interval / 2.0: E_T_TWO_STEPS} if graded and disc["degree"] == 2 and tc["method"] == "bdf" and \
        int(tc.get("order", 2)) == 3 and not tc.get("adaptive") else None
    take(*_cheapest(SAFETY * target, e_h0, p0, e_t0, q0, cells0, dt0, free_mesh, free_dt, interval, t_end, 4, graded,
                    e_t_at=two))
    rounds = []
    est = None
    runs = {} if runs is None else runs
    for k in range(max_rounds):
        est, main = estimate(cfg, comm, samples=samples, runs=runs, predict=True)
        rounds.append({"cells": copy.deepcopy(dom.get("cells")), "dt": tc["dt"], "degree": disc.get("degree"),
                       "space": est["space"], "time": est["time"], "largest_bound": est["largest_bound"],
                       "seconds": est["estimate_wall_seconds"]})
        if log:
            log(f"accuracy: round {k + 1}: cells {dom.get('cells')}, dt {tc['dt']:.4g} s: estimated error "
                f"{est['largest_bound']:.2e} (space and time parts added; largest space {est['space']:.2e}, time "
                f"{est['time']:.2e}), target {target:.1e}")
        if est["largest_bound"] <= target:
            break
        if not (free_mesh or free_dt):
            break          # what is left to refine was given by the user
        # (the fallback: the a-priori model's order, at most the quantity's own: 1 for P1's σ_xx)
        p = _order(est, "space", 1.0, max(p_nominal.values()),
                   {name: min(p0, v) for name, v in p_nominal.items()})
        q = _order(est, "time", 0.5, q0, q0)
        e_h = est["space"] if np.isfinite(est["space"]) else 0.0
        e_t = est["time"] if np.isfinite(est["time"]) else 0.0
        cells = dom.get("cells")
        n, h = _cheapest(0.8 * target, e_h, p, e_t, q, cells, tc["dt"], free_mesh, free_dt, interval, t_end, 4, graded)
        # never coarser than what missed the target
        n = max(n, cells) if free_mesh else cells
        h = min(h, tc["dt"]) if free_dt else tc["dt"]
        if (n, h) == (cells, tc["dt"]):
            # the model sees nothing to gain: refine what carries the larger error
            if free_mesh and (e_h >= e_t or not free_dt):
                n = 4 * math.ceil(cells * 1.5 / 4)
            elif free_dt:
                h = _divides(interval, tc["dt"] / 1.5)
        take(n, h)
    if final:
        est, _ = estimate(cfg, comm, samples=samples, runs=runs, target=target)
    return cfg, est, rounds


def _order(est: dict, part: str, lo: float, hi: float, nominal) -> float:
    """The observed order of the quantity with the largest error of that part: the one the
    refinement must bring down (clamped to [lo, hi]); the `nominal` order (a number, or one per
    quantity) where that quantity's triple is outside the asymptotic range. (soft_fast at 1e-4: a round's space
    triple on 428 cells, not converging at a consistent rate, gave order 1 and an estimate
    14× the previous round's on the same mesh; refining by it chose 2420 cells, a 15.6 s
    run, where 1024 cells met 1e-5 in 2.6 s.)"""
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


LABELS = {"disp_left": "left edge", "disp_right": "right edge", "centroid": "centroid",
          "sigma_xx_max": "sigma_xx max", "profile_sigma_xx": "final sigma_xx profile", "profile_u_x": "final u_x profile"}


def record(est: dict, target: float | None, rounds: list | None = None) -> dict:
    """What run.json keeps of an estimate (plain floats; NaN as None)."""
    def f(x):
        return None if x is None or not np.isfinite(x) else float(x)
    out = {"target": target, "largest": f(est["largest"]), "largest_bound": f(est.get("largest_bound")),
           "space": f(est["space"]), "time": f(est["time"]),
           "meets_target": None if target is None or not np.isfinite(est["largest"]) else bool(est["largest"] <= target),
           "quantities": {q: {k: f(v) for k, v in e.items()} for q, e in est["quantities"].items()},
           "space_order": {q: f(v) for q, v in est["space_order"].items()},
           "time_order": {q: f(v) for q, v in est["time_order"].items()},
           "time_order_common": f(est.get("time_order_common")), "time_refined": bool(est.get("time_refined")),
           "asymptotic": est["asymptotic"], "notes": est["notes"],
           "seconds": round(est["estimate_wall_seconds"], 3),
           "companions_in_worker": companions.in_worker_count(),
           "companion_worker_timed_out": companions.worker_timed_out(),
           "method": "Richardson extrapolation with observed orders from companion runs (step coarsened by 2 and "
                     "4, or refined by 2 where those are pre-asymptotic or the run takes two steps per report "
                     "interval, one median order; mesh at 2 dt (at dt for two steps per interval) refined "
                     "and coarsened by 2 on an interval, coarsened by 2 and 4 elsewhere); total: the signed "
                     "space and time parts added per report time; bound: their sizes added"}
    if rounds is not None:
        out["rounds"] = rounds
    return out


def summary_line(est: dict) -> str:
    q = est["quantities"]
    edges = max(q["disp_left"]["total"], q["disp_right"]["total"])
    return (f"estimated relative error: edges {edges:.1e}, centroid {q['centroid']['total']:.1e}, "
            f"sigma_xx max {q['sigma_xx_max']['total']:.1e}, final profile "
            f"{max(q['profile_sigma_xx']['total'], q['profile_u_x']['total']):.1e} "
            f"(largest {est['largest']:.1e}: space {est['space']:.1e}, time {est['time']:.1e})")


def warnings_of(est: dict, target: float | None) -> list[str]:
    out = list(est["notes"])          # a part not estimated, and why
    if target is not None and np.isfinite(est["largest"]) and est["largest"] > target:
        worst = max(est["quantities"], key=lambda k: np.nan_to_num(est["quantities"][k]["total"]))
        out.append(f"the estimated error {est['largest']:.2e} ({LABELS[worst]}) exceeds the target {target:.1e}"
                   + ("" if est.get("free") else ": the discretisation the config gives cannot meet it"))
    # an estimate far below the target need not be sharp: no warning for it
    bad = [LABELS[k] for k, v in est["asymptotic"].items()
           if not v and (target is None or not est["quantities"][k]["total"] < 0.1 * target)]
    if bad:
        out.append("the error estimate of " + ", ".join(bad) + " is outside the asymptotic range (the coarsened "
                   "runs do not converge at a consistent rate): it is a rough bound, refine to trust it")
    return out


# -- the run command's use -------------------------------------------------------------
class Chosen:
    """A discretisation chosen for a target, its estimate and what was said on the way."""
    def __init__(self, cfg, est, rounds, messages, t_end, runs=None):
        self.cfg, self.est, self.rounds, self.messages, self.t_end = cfg, est, rounds, messages, t_end
        self.runs = {} if runs is None else runs     # the companions run: the estimate after the run reuses them


def _wanted(cfg: dict) -> tuple[float | None, bool]:
    acc = cfg.get("accuracy") or {}
    target = acc.get("target")
    est = acc.get("estimate")
    if est is None:
        # by default where the companion runs are cheap: reductions reported along one
        # axis (the strip); elsewhere on request or with a target
        from cellmig.registries import REDUCTIONS
        red = REDUCTIONS.get(cfg["model"]["reduction"]["type"])
        est = target is not None or len(getattr(red, "summary_axes", "xy")) == 1
    return target, bool(est) and cfg["model"].get("mechanics", True)


def wanted(cfg: dict) -> bool:
    """Whether a run of `cfg` gets its error estimated."""
    return _wanted(cfg)[1]


def _described(out: dict) -> str:
    d, t = out["domain"], out["time"]
    step = "adaptive" if t.get("adaptive") else f"dt = {t['dt']:.4g} s"
    scheme = t["method"] + (str(t.get("order", 2)) if t["method"] == "bdf" else "")
    return f"P{out['discretisation']['degree']}, {d.get('cells', d.get('cell_size'))} cells, {scheme}, {step}"


def choose_for_run(cfg: dict, comm, made: dict | None = None) -> Chosen | None:
    """For `cellmig run`: the discretisation meeting accuracy.target (None without a target);
    `made`: runs already made, by companion_key (the speculative run: at two steps per
    report interval the choice's round needs it as a companion)."""
    target, _ = _wanted(cfg)
    if target is None or not cfg["model"].get("mechanics", True):
        return None
    given = set(cfg.get("_given", ()))
    msgs = []
    if given:
        msgs.append("accuracy: keeping what the config gives: " + ", ".join(sorted(given)))
    runs = dict(made or {})
    # the main run is the run with outputs: made once, after the choice
    out, est, rounds = choose(cfg, comm, target, given, int(cfg["accuracy"].get("samples", DEFAULT_SAMPLES)),
                              log=msgs.append, runs=runs, final=False)
    msgs.append(f"accuracy: chose {_described(out)}")
    out["_given"] = sorted(given | set(CHOSEN_KEYS))
    return Chosen(out, est, rounds, msgs, float(out["time"]["end"]), runs)


class Rechoose(Exception):
    """The speculative run was not the discretisation the choice made: `chosen` is."""

    def __init__(self, chosen: Chosen, why: str):
        super().__init__(why)
        self.chosen = chosen


class Speculation:
    """The choice's first candidate run as the run itself while the companion worker runs the
    candidate's companions (cellmig/app/companions.py): where the first round meets the target
    (the default scene; homogeneous.yaml at 1e-2 … 1e-5), the run and its companions take the
    time of the longer of the two instead of their sum. `confirm` makes the choice (its first
    round from the worker's companions) after the run: the same discretisation keeps the run;
    another raises Rechoose, and the run is made again as chosen (the first was then the
    price of guessing: it ran beside the companions, so it costs at most its own length)."""

    def __init__(self, user_cfg: dict, cfg: dict, comm):
        self.user_cfg, self.cfg, self.comm = user_cfg, cfg, comm
        self.messages = [f"accuracy: running the first candidate, {_described(cfg)}, while its companion runs "
                         "go on the other core; the choice is confirmed after the run"]

    def confirm(self, failed: bool = False, main: dict | None = None) -> Chosen:
        """`main`: the run made, sampled (a RunSampler's result), for the choice to reuse;
        its wall also times this process for the pool, so that a silent worker is waited
        for a bounded time even where the worker was given every companion."""
        made = {companion_key(self.cfg): main} if main is not None and not failed else None
        if main is not None:
            companions.pool(self.comm).timed_here(companions.cost(self.cfg), float(main["wall"]))
        chosen = choose_for_run(self.user_cfg, self.comm, made)
        same = chosen.cfg == self.cfg
        if same and not failed:
            chosen.messages.append("accuracy: the run made is the one chosen")
            return chosen
        if same:
            return chosen                    # the chosen discretisation failed: so does the run
        raise Rechoose(chosen, f"accuracy: the choice is {_described(chosen.cfg)}, not the candidate run"
                       + (" (which failed)" if failed else "") + ": running it")


def speculate(cfg: dict, comm) -> Speculation | None:
    """A Speculation for `cellmig run`, where a companion worker runs beside this process
    (one process, two cores) and the discretisation of an interval is to be chosen; else
    None. (Not in 2D/3D: the run would go on one BLAS thread, and a slab's MUMPS
    factorisation is 1.3× slower on one than on two; there the companions are coarser than
    the run and share the cores without it.)"""
    target, _ = _wanted(cfg)
    if target is None or not cfg["model"].get("mechanics", True) or not _one_dimensional(cfg):
        return None
    pool = companions.pool(comm)
    if pool.worker is None or pool.worker.broken:
        return None
    given = set(cfg.get("_given", ()))
    samples = int(cfg["accuracy"].get("samples", DEFAULT_SAMPLES))
    first, _, _ = choose(cfg, comm, target, given, samples, max_rounds=0, final=False)
    # the companions as the choice's first round will ask for them (before `_given` is set
    # for the run: the pool knows a companion by its whole config)
    # this process's share: the run, and its figures where it draws them (FIGURES_COST)
    busy = companions.cost(first) + (companions.FIGURES_COST if cfg["output"].get("figures", True) else 0.0)
    pool.prefetch([(companions.key_of(c, samples), c, samples) for c in companion_list(first, samples)],
                  busy=busy)
    first["_given"] = sorted(given | set(CHOSEN_KEYS))
    return Speculation(cfg, first, comm)


def report_for_run(cfg: dict, comm, t_end: float, sim, chosen: Chosen | None, log, main: dict | None = None) -> dict | None:
    """After a completed run: its error estimate (from the choice when it was made for this
    very run, else by companion runs now; `main`: the run itself, sampled by a RunSampler),
    logged in one line and kept for run.json."""
    target, wanted = _wanted(cfg)
    if not wanted:
        return None
    samples = int(cfg["accuracy"].get("samples") or DEFAULT_SAMPLES)
    if chosen is not None and abs(chosen.t_end - t_end) <= 1e-9 * t_end:
        # the companions of the choice, and the run itself as the main run
        est, _ = estimate(chosen.cfg, comm, main=main, samples=samples, runs=chosen.runs, target=target)
        rounds = chosen.rounds
        est["free"] = True
    else:
        c = copy.deepcopy(cfg)
        c["time"]["end"] = t_end
        est, _ = estimate(c, comm, main=main, samples=samples, target=target)
        rounds = None
    log(summary_line(est))
    for w in warnings_of(est, target):
        sim.warnings.append(w)
        log("warning: " + w)
    return record(est, target, rounds)
