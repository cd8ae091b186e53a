"""The free parameters of a fit: registered config parameters (with their unit and range),
their bounds and the scaling the optimiser works in.

A parameter that is positive over decades (a range with minimum ≥ 0 and a positive start
value, e.g. γ, ξ, κ) is fitted in log θ; any other in θ / s with s its start value's
magnitude (or 1 in its unit). Bounds: the registered range, narrowed by `--free KEY="lo..hi"`
(units allowed, e.g. `model.traction.xi="1 Pa..20 Pa"`).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

from cellmig.config.schema import SCHEMA, Typed
from cellmig.config.units import UnitError, to_internal
from cellmig.core.registry import Param


class FreeParameterError(ValueError):
    pass


def param_of(cfg: dict, key: str) -> Param:
    """The registered Param behind a dotted config key (its type's table for typed sections)."""
    parts = key.split(".")
    spec, data = SCHEMA, cfg
    for i, k in enumerate(parts):
        if isinstance(spec, dict):
            if k not in spec:
                raise FreeParameterError(f"--free {key}: no config key {'.'.join(parts[:i + 1])!r}")
            spec, data = spec[k], (data or {}).get(k) if isinstance(data, dict) else None
            continue
        if isinstance(spec, Typed):
            if not isinstance(data, dict) or "type" not in data:
                raise FreeParameterError(f"--free {key}: {'.'.join(parts[:i])} has no type in this config")
            cls = spec.registry.get(data["type"])
            found = [p for p in cls.params if p.name == k]
            if not found or i != len(parts) - 1:
                names = ", ".join(p.name for p in cls.params if p.kind == "float")
                raise FreeParameterError(f"--free {key}: {data['type']!r} has no parameter {k!r} "
                                         f"(its parameters: {names})")
            return found[0]
        raise FreeParameterError(f"--free {key}: {'.'.join(parts[:i])} is a value, not a section")
    if isinstance(spec, Param):
        return spec
    raise FreeParameterError(f"--free {key}: is a section, not a parameter")


def get_value(cfg: dict, key: str) -> float:
    cur = cfg
    for k in key.split("."):
        cur = cur[k]
    return float(cur)


def with_values(cfg: dict, keys, values) -> dict:
    """A copy of a resolved config with the parameters `keys` set to `values` (internal units)."""
    out = copy.deepcopy(cfg)
    for key, v in zip(keys, values):
        cur = out
        ks = key.split(".")
        for k in ks[:-1]:
            cur = cur[k]
        cur[ks[-1]] = float(v)
    return out


@dataclass
class FreeParameter:
    key: str
    unit: str | None
    start: float
    lower: float
    upper: float
    log: bool
    scale: float

    def to_x(self, theta: float) -> float:
        return math.log(theta) if self.log else theta / self.scale

    def to_theta(self, x: float) -> float:
        return math.exp(x) if self.log else x * self.scale

    def dtheta_dx(self, theta: float) -> float:
        return theta if self.log else self.scale

    def x_bounds(self) -> tuple[float, float]:
        if self.log:
            lo = math.log(self.lower) if self.lower > 0 else -math.inf
            hi = math.log(self.upper) if math.isfinite(self.upper) else math.inf
            return lo, hi
        return self.lower / self.scale, self.upper / self.scale

    def describe(self) -> dict:
        return {"key": self.key, "unit": self.unit, "start": self.start,
                "bounds": [self.lower if math.isfinite(self.lower) else None,
                           self.upper if math.isfinite(self.upper) else None],
                "scaling": "log" if self.log else "linear"}


def parse_free(cfg: dict, spec: str) -> FreeParameter:
    """`KEY` or `KEY=lo..hi` (values with units) → a FreeParameter at the config's value."""
    key, _, rng = spec.partition("=")
    key = key.strip()
    if not key.startswith("model."):
        raise FreeParameterError(f"--free {key}: only model parameters can be fitted (the mesh, the time "
                                 "span and the solver are not parameters of the model's equations)")
    p = param_of(cfg, key)
    if p.kind != "float":
        raise FreeParameterError(f"--free {key}: is a {p.kind}, not a number")
    start = get_value(cfg, key)
    lower = -math.inf if p.minimum is None else float(p.minimum)
    upper = math.inf if p.maximum is None else float(p.maximum)
    rng = rng.strip().strip("\"'")
    if rng:
        if ".." not in rng:
            raise FreeParameterError(f"--free {spec}: expected KEY=LO..HI, e.g. {key}=\"1 Pa..20 Pa\"")
        lo_s, hi_s = (s.strip() for s in rng.split("..", 1))
        try:
            lo = to_internal(lo_s, p.unit) if lo_s else lower
            hi = to_internal(hi_s, p.unit) if hi_s else upper
        except UnitError as exc:
            raise FreeParameterError(f"--free {spec}: {exc}") from None
        if lo < lower or hi > upper:
            raise FreeParameterError(f"--free {spec}: outside the parameter's range "
                                     f"[{lower:g}, {upper:g}] {p.unit or ''}")
        lower, upper = lo, hi
    if not lower < upper:
        raise FreeParameterError(f"--free {spec}: empty range [{lower:g}, {upper:g}]")
    if p.exclusive_minimum and lower == p.minimum:
        lower = p.minimum        # open at the minimum: log scaling never reaches it
    if not (lower <= start <= upper):
        raise FreeParameterError(f"--free {spec}: the config's value {start:g} {p.unit or ''} is outside "
                                 f"[{lower:g}, {upper:g}]; set a start value inside with --set {key}=...")
    log = lower >= 0.0 and start > 0.0
    if log and start <= lower:
        raise FreeParameterError(f"--free {spec}: the start value must lie above the lower bound")
    scale = abs(start) if start != 0.0 else (abs(p.example) if isinstance(p.example, (int, float)) and p.example
                                             else 1.0)
    return FreeParameter(key, p.unit, start, lower, upper, log, scale)
