"""Weighted least squares of free config parameters against observations.

The optimiser is scipy's `least_squares` with the trust-region reflective method: it takes
bounds (a parameter's registered range or the user's), uses the Jacobian the forward
sensitivities give (no finite differences of the model), and is a Gauss–Newton /
Levenberg–Marquardt hybrid, so the Gauss–Newton covariance at its solution is the usual
linearised one. PETSc TAO would do as well, but through petsc4py its bound-constrained
least-squares solver (BRGN) needs the residual Jacobian as a PETSc Mat and gives nothing
scipy does not for a handful of parameters.

Each evaluation is one model run with its sensitivities (`sensitivity.run_with_sensitivities`);
the residual and the Jacobian of the same point come from the same run (cached), so a
point costs one run whether the optimiser accepts it or not.

Residuals r_i = (model_i − data_i)/sd_i. With an `_sd` column for every fitted column the
covariance is (JᵀJ)⁻¹ (absolute standard deviations: χ² tests the fit); where a column has
none its values weigh 1 in internal units (μm, kPa) and the covariance is scaled by
χ²/dof (the standard deviation estimated from the scatter, as curve_fit does by default).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .parameters import with_values
from .sensitivity import run_with_sensitivities

CORRELATION_LIMIT = 0.99
SINGULAR_RCOND = 1e-10


class FitFailure(RuntimeError):
    """The fit cannot report a point: its χ² is not finite, or the model fails where the
    optimiser ended (a message for the user, not a traceback)."""


class Evaluator:
    """Residuals and their Jacobian in the optimiser's variables x, one run per point."""

    def __init__(self, cfg, free, obs, comm=None, log=None, on_run=None):
        self.cfg, self.free, self.obs, self.comm = cfg, free, obs, comm
        self.keys = [p.key for p in free]
        self.scales = [p.scale for p in free]
        self.mask = obs.mask
        sd = obs.sd.copy()
        self.absolute = bool(not np.isnan(obs.sd[obs.mask]).any())
        sd[np.isnan(sd)] = 1.0
        self.sd = sd
        self.data = obs.values
        self.cache = {}
        self.runs = self.solves = 0
        self.failed = 0
        self.seconds = 0.0
        self.log = log or (lambda m: None)
        # called after each model run with {parameter: value} and its chi2 (None: the run failed)
        self.on_run = on_run or (lambda theta, chi2, error=None: None)

    def theta(self, x):
        return np.array([p.to_theta(float(v)) for p, v in zip(self.free, x)])

    def evaluate(self, x):
        key = tuple(float(v) for v in x)
        if key in self.cache:
            return self.cache[key]
        th = self.theta(x)
        t0 = time.perf_counter()
        from cellmig.core.timestepping import StepFailure
        try:
            vals, ders, info = run_with_sensitivities(self.cfg, self.keys, th, self.obs.times, self.obs.columns,
                                                      self.scales, self.comm, self.obs.profile_x)
        except StepFailure as exc:
            # a trial point where the model fails: a huge residual, so the trust region shrinks
            self.failed += 1
            self.log(f"  model run failed at {self._fmt(th)}: {exc}")
            self.on_run(dict(zip(self.keys, map(float, th))), None, error=str(exc))
            n = int(self.mask.sum())
            out = (np.full(n, 1e10), np.zeros((n, len(x))), None)
            self.cache[key] = out
            return out
        finally:
            self.seconds += time.perf_counter() - t0
        self.runs += 1
        self.solves += int(info["sensitivity_solves"])
        r = ((vals - self.data) / self.sd)[self.mask]
        Jt = (ders / self.sd[:, :, None])[self.mask]            # d r / d θ
        Jx = Jt * np.array([p.dtheta_dx(t) for p, t in zip(self.free, th)])[None, :]
        out = (r, Jx, {"theta": th, "values": vals, "jac_theta": Jt})
        self.cache[key] = out
        self.log(f"  run {self.runs}: {self._fmt(th)}  chi2 = {float(r @ r):.6g}")
        self.on_run(dict(zip(self.keys, map(float, th))), float(r @ r))
        return out

    def format_point(self, th) -> str:
        """The parameters θ as the log shows them ("gamma = 1e-05 um/(kPa*s), ...")."""
        return self._fmt(th)

    def _fmt(self, th):
        return ", ".join(f"{p.key.split('.')[-1]} = {t:.6g} {p.unit or ''}".rstrip() for p, t in zip(self.free, th))

    def fun(self, x):
        return self.evaluate(x)[0]

    def jac(self, x):
        return self.evaluate(x)[1]


def covariance(Jt: np.ndarray, scales) -> tuple[np.ndarray, bool, float]:
    """(JᵀJ)⁻¹ through the SVD of J scaled by the parameters' magnitudes; (cov, singular, rcond)."""
    D = np.asarray(scales, float)
    Jn = Jt * D[None, :]
    U, s, Vt = np.linalg.svd(Jn, full_matrices=False)
    rcond = float(s.min() / s.max()) if s.size and s.max() > 0 else 0.0
    singular = rcond < SINGULAR_RCOND
    inv = np.where(s > SINGULAR_RCOND * (s.max() if s.size else 0.0), 1.0 / np.where(s > 0, s, 1.0) ** 2, 0.0)
    C = (Vt.T * inv) @ Vt
    return D[:, None] * C * D[None, :], singular, rcond


def fit(cfg, free, obs, comm=None, log=None, max_evaluations: int = 40, x0=None, on_run=None) -> dict:
    """Fit from x0 (the optimiser's variables; default: the parameters' starts); returns the
    fit.json record (without the best run)."""
    from scipy.optimize import least_squares
    ev = Evaluator(cfg, free, obs, comm, log, on_run)
    x0 = np.array([p.to_x(p.start) for p in free]) if x0 is None else np.asarray(x0, float)
    lo, hi = zip(*(p.x_bounds() for p in free))
    t0 = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            res = least_squares(ev.fun, x0, jac=ev.jac, bounds=(np.array(lo), np.array(hi)), method="trf",
                                x_scale=1.0, xtol=1e-6, ftol=1e-8, gtol=1e-8, max_nfev=max_evaluations)
        except ValueError as exc:       # scipy's "Residuals are not finite in the initial point"
            raise FitFailure(f"the fit cannot start: {exc} (chi2 at the start is {_chi2_at(ev, x0)})") from None
    wall = time.perf_counter() - t0
    if not np.all(np.isfinite(res.x)):
        raise FitFailure(f"the optimiser ended at a parameter that is not a number ({res.x.tolist()}): chi2 "
                         f"overflowed or became NaN along the way ({res.message})")
    r, _, extra = ev.evaluate(res.x)
    th = ev.theta(res.x)
    if extra is None:
        raise FitFailure(f"the model run fails at the optimiser's last point ({ev.format_point(th)}); "
                         f"{ev.failed} of {ev.runs + ev.failed} runs failed")
    with np.errstate(over="ignore", invalid="ignore"):
        chi2 = float(r @ r)
    if not math.isfinite(chi2):
        raise FitFailure(f"chi2 = {chi2} at {ev.format_point(th)}: the weighted residuals overflow float64 "
                         "(data values or 1/sd too large)")
    Jt = extra["jac_theta"]
    n, m = len(r), len(free)
    dof = n - m
    C, singular, rcond = covariance(Jt, [max(abs(t), p.scale) for p, t in zip(free, th)])
    scale = 1.0 if ev.absolute else (chi2 / dof if dof > 0 else math.nan)
    C = C * scale
    se = np.sqrt(np.clip(np.diag(C), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = C / np.outer(se, se)
    warnings = fit_warnings(free, th, Jt, se, corr, singular, rcond, n, ev.absolute)
    at_data = model_at_data(obs, extra["values"])
    params = {}
    for k, (p, t) in enumerate(zip(free, th)):
        params[p.key] = {"value": float(t), "stderr": float(se[k]), "unit": p.unit, "start": p.start,
                         "bounds": p.describe()["bounds"], "scaling": p.describe()["scaling"]}
    return {
        "parameters": params,
        "covariance": C.tolist(),
        "correlations": np.where(np.isfinite(corr), corr, np.nan).tolist(),
        "order": [p.key for p in free],
        "chi2": chi2, "dof": dof, "reduced_chi2": chi2 / dof if dof > 0 else None,
        "observations": n, "columns": obs.columns, "absolute_sd": ev.absolute,
        "model_runs": ev.runs, "failed_runs": ev.failed, "sensitivity_solves": ev.solves,
        "optimiser": {"method": "scipy.optimize.least_squares trf", "status": int(res.status),
                      "message": str(res.message), "success": bool(res.success), "nfev": int(res.nfev),
                      "njev": int(res.njev) if res.njev is not None else None},
        "seconds": wall, "warnings": warnings,
        "model_at_data": at_data,
    }


def fit_warnings(free, th, Jt, se, corr, singular: bool, rcond: float, n: int, absolute: bool) -> list[str]:
    """What limits the fitted values: a singular JᵀJ, correlated or unmeasurable parameters,
    no degrees of freedom, columns without _sd, parameters at a bound."""
    m = len(free)
    warnings = []
    if singular:
        warnings.append(f"the parameters are not identifiable from these data: J^T J is singular "
                        f"(reciprocal condition {rcond:.2g}); the standard errors of the combinations it cannot "
                        "see are left out (pseudo-inverse)")
    for i in range(m):
        for j in range(i + 1, m):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > CORRELATION_LIMIT:
                warnings.append(f"{free[i].key} and {free[j].key} are not separately identifiable: correlation "
                                f"{corr[i, j]:+.4f} (|corr| > {CORRELATION_LIMIT})")
    warnings += unmeasurable(free, th, Jt, se)
    if n - m <= 0:
        warnings.append(f"{n} observations for {m} parameters: no degrees of freedom left")
    if not absolute:
        warnings.append("some columns have no _sd: their values weigh 1 in internal units (um, kPa) and the "
                        "covariance is scaled by chi2/dof")
    for p, t in zip(free, th):
        # atol: a bound of 0 is reached only approximately (log scaling never gets there)
        near = 1e-6 * p.scale
        if np.isclose(t, p.lower, rtol=1e-6, atol=near) or np.isclose(t, p.upper, rtol=1e-6, atol=near):
            warnings.append(f"{p.key} = {t:.6g} is at a bound: its standard error is not meaningful")
    return warnings


def model_at_data(obs, model) -> list[dict]:
    """The fitted model beside every observed value (with its sd where the data give one)."""
    at_data = []
    for i, k in zip(*np.nonzero(obs.mask)):
        row = {"t": float(obs.times[i]), "column": obs.names[k], "data": float(obs.values[i, k]),
               "model": float(model[i, k])}
        if not np.isnan(obs.sd[i, k]):
            row["sd"] = float(obs.sd[i, k])
        at_data.append(row)
    return at_data


# a parameter whose doubling moves the weighted residuals by less than this (in standard
# deviations, or internal units where the data give none) has no measurable effect on them;
# and one whose standard error is this many times its own size is not constrained by them
NO_EFFECT = 1e-6
UNCONSTRAINED = 1e3


def unmeasurable(free, th, Jt, se) -> list[str]:
    """Warnings naming each parameter the data do not constrain: its sensitivity column
    (scaled by the parameter's size) is ~0, absolutely or beside the others', or its standard
    error is orders beyond its value. J^T J's singularity alone names no parameter, and a
    single parameter is never "correlated": this is the warning that says which one."""
    size = np.array([max(abs(t), p.scale) for p, t in zip(free, th)])
    effect = np.linalg.norm(Jt, axis=0) * size if Jt.size else np.zeros(len(free))
    top = float(effect.max()) if effect.size else 0.0
    out = []
    for k, p in enumerate(free):
        if effect[k] <= NO_EFFECT or effect[k] <= 1e-8 * top:
            out.append(f"{p.key} has no measurable effect on the data: not identifiable; its standard error is "
                       f"meaningless (doubling it moves the weighted residuals by {effect[k]:.2g})")
        elif not np.isfinite(se[k]) or se[k] > UNCONSTRAINED * size[k]:
            out.append(f"{p.key} is not constrained by the data: its standard error {se[k]:.3g} {p.unit or ''} is "
                       f"{se[k] / size[k]:.2g} times its size, so the value means nothing")
    return out


def _chi2_at(ev, x) -> str:
    try:
        r = ev.evaluate(x)[0]
        with np.errstate(over="ignore", invalid="ignore"):
            return f"{float(r @ r):g}"
    except Exception:       # the message above is what matters; this number is a courtesy
        return "unknown"


def cost_in_runs(cfg, record, obs, comm=None) -> float:
    """A plain run's seconds at the fitted point (no sensitivities): the unit of the cost."""
    keys = record["order"]
    vals = [record["parameters"][k]["value"] for k in keys]
    t0 = time.perf_counter()
    run_with_sensitivities(with_values(cfg, keys, vals), [], [], obs.times, obs.columns, comm=comm,
                           profile_x=obs.profile_x)
    return time.perf_counter() - t0


def figure(path, obs, history_csv, record):
    """Data (with their standard deviations) against the fitted model's history, one panel per column."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import csv
    rows = list(csv.DictReader(open(history_csv)))
    t = np.array([float(r["t"]) for r in rows]) / 3600.0
    n = len(obs.columns) + (1 if len(obs.profile_x) else 0)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n if obs.columns else 7.0, 3.6 if obs.columns else 4.2),
                             squeeze=False)
    if len(obs.profile_x):
        ax = axes[0, n - 1]
        nc = len(obs.columns)
        by_t = {}
        for r in record["model_at_data"]:
            if r["column"].startswith("sigma_xx("):
                by_t.setdefault(r["t"], []).append(r)
        for i, (tt, rs) in enumerate(sorted(by_t.items())):
            x = [obs.profile_x[obs.names.index(r["column"]) - nc] for r in rs]
            c = f"C{i % 10}"
            ax.plot(x, [r["model"] for r in rs], "-", color=c, label=f"{tt / 3600:g} h")
            ax.errorbar(x, [r["data"] for r in rs], yerr=[r.get("sd", 0.0) for r in rs], fmt="o", ms=3, color=c,
                        capsize=2)
        ax.set_xlabel("x [um] (current)")
        ax.set_ylabel("sigma_xx [kPa]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, title="lines: model, dots: data", title_fontsize=8)
    units = {"x_min": "um", "x_max": "um", "x_centroid": "um", "sigma_xx_max": "kPa"}
    for k, col in enumerate(obs.columns):
        ax = axes[0, k]
        m = obs.mask[:, k]
        y = np.array([float(r[col]) for r in rows])
        ax.plot(t, y, "-", color="C0", label="fitted model")
        sd = obs.sd[m, k]
        ax.errorbar(obs.times[m] / 3600.0, obs.values[m, k], yerr=None if np.isnan(sd).all() else sd,
                    fmt="o", ms=3.5, color="C3", label="data", capsize=2)
        ax.set_xlabel("t [h]")
        ax.set_ylabel(f"{col} [{units[col]}]")
        ax.grid(alpha=0.3)
    txt = "\n".join(f"{key.split('.')[-1]} = {v['value']:.4g} ± {v['stderr']:.2g} {v['unit'] or ''}"
                    for key, v in record["parameters"].items())
    if obs.columns:
        axes[0, 0].legend(loc="best", fontsize=8, title=txt, title_fontsize=8)
    else:
        axes[0, 0].set_title(txt, fontsize=8)
    fig.suptitle(f"cellmig fit: chi2 = {record['chi2']:.4g}, dof = {record['dof']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
