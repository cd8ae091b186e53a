"""The observations of a fit: a CSV file with a header.

Columns are named as in history.csv — `t` (s) and any of `x_min`, `x_max`, `x_centroid` (μm),
`sigma_xx_max` (kPa) — each optionally with `<column>_sd`, the standard deviation of each
value; or, for stress profiles along a strip, `t, x, sigma_xx[, sigma_xx_sd]` (x the current
position in μm, rows ordered by t and by x within a time). A unit in brackets after a name (`t [h]`, `x_max [mm]`, `sigma_xx_max [Pa]`) is
converted with cellmig's unit parser; without one the column is in the internal unit. An
empty cell is a value not observed at that time; lines starting with `#` are comments.
Every error names the file and the line and ends the command with exit status 2.
"""
from __future__ import annotations

import csv
import difflib
import math
import re
from dataclasses import dataclass, field

import numpy as np

from cellmig.config.units import UnitError, to_internal
from cellmig.config.yamlio import read_text

from .observables import CURVE_COLUMNS

DATA_LIMIT = 100_000_000     # bytes: a few million observations; a FIFO or a device is refused at once
# A value's residual (model − value)/sd is squared and summed into χ²: values and weights
# 1/sd beyond these bounds (internal units) would overflow it (1e308) or leave no digits of
# the model in it; no observation of a monolayer comes near them.
MAX_VALUE = 1e100
MAX_WEIGHT = 1e100
_HEADER = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[([^\]]*)\])?\s*$")


class DataError(ValueError):
    def __init__(self, path, line, message):
        self.path, self.line, self.message = path, line, message
        super().__init__(f"{path}:{line}: {message}" if line else f"{path}: {message}")


@dataclass
class Observations:
    path: str
    times: np.ndarray                 # (ntimes,) s, strictly increasing
    columns: list                     # the observed history columns
    values: np.ndarray                # (ntimes, ncolumns), NaN where not observed
    sd: np.ndarray                    # (ntimes, ncolumns), NaN where not given
    lines: np.ndarray                 # (ntimes,) line numbers, for messages
    units: dict = field(default_factory=dict)   # column -> unit the file gave (for the figure)
    profile_x: np.ndarray = field(default_factory=lambda: np.zeros(0))   # σ_xx profile positions (μm)

    @property
    def names(self) -> list:
        """A name per value column: the history columns, then `sigma_xx(x=...)` per profile position."""
        return list(self.columns) + [f"sigma_xx(x={x:.6g})" for x in self.profile_x]

    @property
    def mask(self) -> np.ndarray:
        return ~np.isnan(self.values)

    @property
    def count(self) -> int:
        return int(self.mask.sum())


def _factor(path, line, name, unit, internal):
    """Multiplier from the header's unit to the internal one."""
    if not unit:
        return 1.0
    try:
        return to_internal(f"1 {unit}", internal)
    except UnitError as exc:
        raise DataError(path, line, f"column {name!r}: unit [{unit}]: {exc}") from None


def _check_weighable(path, line, name, value, sd, unit):
    """DataError where a value or its weight 1/sd (internal units) would overflow χ²."""
    if not math.isnan(value) and abs(value) > MAX_VALUE:
        raise DataError(path, line, f"column {name!r}: {value:g} {unit} is beyond what a fit can weigh: "
                                    f"|value| must be <= {MAX_VALUE:g} {unit} (chi2 would overflow)")
    if not math.isnan(sd) and sd > MAX_VALUE:
        raise DataError(path, line, f"column {name}_sd: {sd:g} {unit} is beyond what a fit can weigh: "
                                    f"a standard deviation must be <= {MAX_VALUE:g} {unit}")
    if not math.isnan(sd) and sd > 0 and (1.0 / sd > MAX_WEIGHT or (not math.isnan(value) and abs(value) / sd > MAX_WEIGHT)):
        raise DataError(path, line, f"column {name}_sd: {sd:g} {unit} weighs the residual by {1.0 / sd:.3g}: "
                                    f"1/sd and |value|/sd must be <= {MAX_WEIGHT:g} (chi2 would overflow)")


def read(path: str, t_end: float | None = None) -> Observations:
    rows = _rows(path)
    hline, header = rows[0]
    names, factors, units = _header(path, hline, header)
    if any(n in PROFILE_COLUMNS for n in names):
        return _read_profiles(path, hline, rows, names, factors, units, t_end)
    return _read_curves(path, hline, rows, names, factors, units, t_end)


def _rows(path: str) -> list:
    """(line number, cells) of every line that is neither blank nor a comment; at least one."""
    try:
        text = read_text(path, DATA_LIMIT, "fit data file")
    except FileNotFoundError:
        raise DataError(path, None, "no such data file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, None, f"cannot read: {exc}") from None
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(text.splitlines()))
            if r and not (len(r) == 1 and not r[0].strip()) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise DataError(path, None, "empty: expected a header line such as `t [h],x_max [um],x_max_sd [um]`")
    return rows


def _header(path: str, hline: int, header: list) -> tuple[list, list, dict]:
    """The header's column names, their factors to internal units and the units given."""
    known = {"t": "s", **CURVE_COLUMNS, **{f"{c}_sd": u for c, u in CURVE_COLUMNS.items()},
             **PROFILE_COLUMNS}
    names, factors, units = [], [], {}
    for cell in header:
        m = _HEADER.match(cell)
        if not m:
            raise DataError(path, hline, f"column {cell!r}: expected a name with an optional unit, e.g. `t [h]`")
        name, unit = m.group(1), (m.group(2) or "").strip()
        if name not in known:
            close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(known)}"
            raise DataError(path, hline, f"unknown column {name!r}{hint}")
        if name in names:
            raise DataError(path, hline, f"column {name!r} appears twice")
        names.append(name)
        factors.append(_factor(path, hline, name, unit, known[name]))
        if unit:
            units[name] = unit
    if "t" not in names:
        raise DataError(path, hline, "no column `t` (the observation times, e.g. `t [h]`)")
    return names, factors, units


def _check_in_run(path, line, t: float, shown: str, t_end: float | None) -> None:
    if t < 0 or (t_end is not None and t > t_end * (1 + 1e-12)):
        raise DataError(path, line, f"t = {shown} is outside the run [0, {t_end:g}] s")


def _curve_numbers(path, line, r: list, names: list, factors: list) -> list[float]:
    """A history row's values in internal units; NaN for an empty cell (not observed)."""
    if len(r) != len(names):
        raise DataError(path, line, f"{len(r)} values, but the header has {len(names)} columns")
    nums = []
    for name, cell, f in zip(names, r, factors):
        cell = cell.strip()
        if cell == "" and name != "t":
            nums.append(math.nan)      # not observed at this time
            continue
        try:
            v = float(cell)
        except ValueError:
            raise DataError(path, line, f"column {name!r}: {cell!r} is not a number") from None
        if not math.isfinite(v):
            raise DataError(path, line, f"column {name!r}: {cell!r} is not a finite number "
                                        "(leave the cell empty for a value not observed)")
        nums.append(v * f)
    return nums


def _check_curve_values(path, line, cols: list, names: list, v: list, s: list) -> None:
    for c, vi, si in zip(cols, v, s):
        if not math.isnan(si) and si <= 0:
            raise DataError(path, line, f"column {c}_sd: a standard deviation must be positive")
        if math.isnan(vi) and not math.isnan(si):
            raise DataError(path, line, f"column {c}_sd given without a value of {c}")
        if not math.isnan(vi) and c + "_sd" in names and math.isnan(si):
            raise DataError(path, line, f"column {c}_sd is empty where {c} has a value")
        _check_weighable(path, line, c, vi, si, CURVE_COLUMNS[c])


def _read_curves(path, hline, rows, names, factors, units, t_end) -> Observations:
    """History columns (x_max, ...; each with an optional `_sd`) at increasing times."""
    cols = [n for n in names if n in CURVE_COLUMNS]
    if not cols:
        raise DataError(path, hline, f"no observed column; expected one of {', '.join(CURVE_COLUMNS)}")
    for n in names:
        if n.endswith("_sd") and n[:-3] not in names:
            raise DataError(path, hline, f"column {n!r} without the column {n[:-3]!r} it belongs to")
    ti = names.index("t")
    times, vals, sds, lines = [], [], [], []
    for line, r in rows[1:]:
        nums = _curve_numbers(path, line, r, names, factors)
        t = nums[ti]
        if times and t <= times[-1]:
            raise DataError(path, line, f"t = {r[ti].strip()} is not after the previous time: times must increase")
        _check_in_run(path, line, t, r[ti].strip(), t_end)
        v = [nums[names.index(c)] for c in cols]
        s = [nums[names.index(c + "_sd")] if c + "_sd" in names else math.nan for c in cols]
        _check_curve_values(path, line, cols, names, v, s)
        times.append(t)
        vals.append(v)
        sds.append(s)
        lines.append(line)
    if not times:
        raise DataError(path, hline, "no data rows after the header")
    obs = Observations(path, np.array(times), cols, np.array(vals, float), np.array(sds, float),
                       np.array(lines), units)
    if obs.count == 0:
        raise DataError(path, hline, "every value is empty: nothing to fit")
    return obs


PROFILE_COLUMNS = {"x": "um", "sigma_xx": "kPa", "sigma_xx_sd": "kPa"}


def _profile_numbers(path, line, r: list, names: list, factors: list) -> dict[str, float]:
    """A profile row's values in internal units, by column name (every cell a number)."""
    if len(r) != len(names):
        raise DataError(path, line, f"{len(r)} values, but the header has {len(names)} columns")
    v = {}
    for n, cell, f in zip(names, r, factors):
        cell = cell.strip()
        try:
            x = float(cell)
        except ValueError:
            raise DataError(path, line, f"column {n!r}: {cell!r} is not a number") from None
        if not math.isfinite(x):
            raise DataError(path, line, f"column {n!r}: {cell!r} is not a finite number")
        v[n] = x * f
    return v


def _check_profile_row(path, line, v: dict) -> None:
    if "sigma_xx_sd" in v and v["sigma_xx_sd"] <= 0:
        raise DataError(path, line, "column sigma_xx_sd: a standard deviation must be positive")
    _check_weighable(path, line, "sigma_xx", v["sigma_xx"], v.get("sigma_xx_sd", math.nan), "kPa")
    if abs(v["x"]) > MAX_VALUE:
        raise DataError(path, line, f"column 'x': {v['x']:g} um is beyond any strip (|x| <= {MAX_VALUE:g} um)")


def _read_profiles(path, hline, rows, names, factors, units, t_end) -> Observations:
    """`t, x, sigma_xx[, sigma_xx_sd]`: σ_xx at current positions x along the strip, at given
    times (rows of one time together, x increasing within it)."""
    other = [n for n in names if n not in PROFILE_COLUMNS and n != "t"]
    if other:
        raise DataError(path, hline, f"a profile file (t, x, sigma_xx) cannot also have {', '.join(other)}: "
                                     "give the history columns in a file of their own")
    for n in ("x", "sigma_xx"):
        if n not in names:
            raise DataError(path, hline, f"a profile file needs the columns t, x and sigma_xx (no {n!r})")
    col = {n: names.index(n) for n in names}
    recs = []
    last = None
    for line, r in rows[1:]:
        v = _profile_numbers(path, line, r, names, factors)
        t, x = v["t"], v["x"]
        if last is not None and (t < last[0] or (t == last[0] and x <= last[1])):
            raise DataError(path, line, f"t = {r[col['t']].strip()}, x = {r[col['x']].strip()}: rows must be "
                                        "ordered by t, and by increasing x within a time")
        _check_in_run(path, line, t, r[col['t']].strip(), t_end)
        _check_profile_row(path, line, v)
        recs.append((t, x, v["sigma_xx"], v.get("sigma_xx_sd", math.nan), line))
        last = (t, x)
    if not recs:
        raise DataError(path, hline, "no data rows after the header")
    return _profile_grid(path, recs, units)


def _profile_grid(path, recs: list, units: dict) -> Observations:
    """The profile rows as a (times × positions) grid, NaN where a time lacks a position."""
    times = np.unique([r[0] for r in recs])
    xs = np.unique([r[1] for r in recs])
    vals = np.full((len(times), len(xs)), np.nan)
    sds = np.full_like(vals, np.nan)
    lines = np.zeros(len(times), int)
    for t, x, s, sd, line in recs:
        i, k = np.searchsorted(times, t), np.searchsorted(xs, x)
        vals[i, k], sds[i, k] = s, sd
        lines[i] = lines[i] or line
    return Observations(path, times, [], vals, sds, lines, units, xs)


def write_profiles(path: str, times, xs, values, sd=None, time_unit: str = "s"):
    """A profile data file (`t, x, sigma_xx[, sigma_xx_sd]`): values[i][k] at times[i], xs[i][k]."""
    f = to_internal(f"1 {time_unit}", "s")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"t [{time_unit}]", "x [um]", "sigma_xx [kPa]"] + (["sigma_xx_sd [kPa]"] if sd is not None else []))
        for i, t in enumerate(times):
            for k, x in enumerate(xs[i]):
                w.writerow([repr(float(t) / f), repr(float(x)), repr(float(values[i][k]))]
                           + ([repr(float(sd[i][k]))] if sd is not None else []))


def write(path: str, times, columns, values, sd=None, time_unit: str = "s"):
    """A data file in the format `read` takes (synthetic data, tests, the Fig. 5 config)."""
    f = to_internal(f"1 {time_unit}", "s")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        head = [f"t [{time_unit}]"]
        for c in columns:
            head.append(f"{c} [{CURVE_COLUMNS[c]}]")
            if sd is not None:
                head.append(f"{c}_sd [{CURVE_COLUMNS[c]}]")
        w.writerow(head)
        for i, t in enumerate(times):
            row = [repr(float(t) / f)]
            for k in range(len(columns)):
                row.append(repr(float(values[i][k])))
                if sd is not None:
                    row.append(repr(float(sd[i][k])))
            w.writerow(row)
