"""Richardson extrapolation with observed orders, on sampled runs (docs/accuracy.md).

A sampled run is a dict: `t` (the report times), the series SERIES at those times, the
final profiles PROFILES at the points `profile_X`, `wall`, `unknowns`, `steps`.
"""
from __future__ import annotations

import math
import statistics

import numpy as np

SERIES = ("disp_left", "disp_right", "centroid", "sigma_xx_max")
PROFILES = ("profile_sigma_xx", "profile_u_x")
QUANTITIES = SERIES + PROFILES
ROUNDOFF = 1e-11             # relative differences below this are round-off, not error


def scales(run: dict) -> dict:
    """What each quantity's error is relative to: the edges and centroid the largest edge
    displacement, σ_xx max and the profiles their largest magnitude."""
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
    series, the root mean square over the midline points for profiles (σ_xx of a P1 run
    jumps at cell faces: a maximum would measure where the points fall)."""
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
    stands; both clamped to [p_min, p_max]). Signed, so that the space and time parts of a
    run add as they do in the run. Returns the error, the observed order and whether it is
    in the asymptotic range."""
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
    noisy sample at coarse steps."""
    ps = []
    for q in QUANTITIES:
        m_f, m_c = measure(q, vf[q], sc[q]), measure(q, vc[q], sc[q])
        if m_f > ROUNDOFF and m_c > 0:
            ps.append(math.log2(m_c / m_f))
    return float(statistics.median(ps)) if ps else None


def one_dimensional(cfg: dict) -> bool:
    """Whether the scene's domain is a line (its type's declared dimension: 1)."""
    from cellmig.registries import DOMAINS
    kind = cfg.get("domain", {}).get("type")
    return kind is not None and getattr(DOMAINS.get(kind), "dim", None) == 1


def nominal_orders(cfg: dict) -> tuple[dict, float]:
    """The largest orders the extrapolation accepts, the schemes' own. In space: for the
    displacements (edges, centroid) degree + 1, and 2·degree on an interval, where the
    Galerkin solution's values at the nodes superconverge (the edges are nodes); for σ_xx
    max (a stress, taken at its peak) degree + 1 on an interval, degree elsewhere; for the
    final profiles degree + 1 (u_x) and degree (σ_xx: a gradient). In time the scheme's
    order. Observed orders above them come from pre-asymptotic coarse companions and would
    make the estimate optimistic."""
    deg = int(cfg["discretisation"]["degree"])
    t = cfg["time"]
    q = {"beuler": 1, "bdf": int(t["order"]), "cn": 2, "theta": 2 if float(t["theta"]) == 0.5 else 1}
    line = one_dimensional(cfg)
    nodal = 2 * deg if line else deg + 1
    space = {"disp_left": nodal, "disp_right": nodal, "centroid": nodal, "sigma_xx_max": deg + 1 if line else deg,
             "profile_sigma_xx": deg, "profile_u_x": deg + 1}
    return ({k: float(v) for k, v in space.items()}, float(q.get(t["method"], 1)))
