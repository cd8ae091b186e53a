"""Quantities with units at the edges, internal units (μm, s, nN ⇒ kPa) inside.

"2.5 kPa", "0.3 um^2/s", "57.5 kPa/mm", "8 h", "1 nN/um^3*s" are parsed with pint and
converted to the parameter's internal unit; a quantity of another dimension is an error
that names the dimension expected. A bare number is accepted only for dimensionless
parameters, or as 0 (zero is zero in any unit).
"""
from __future__ import annotations

import math
import re
from functools import lru_cache

DIMENSION_NAMES = {
    "[length]": "a length",
    "[time]": "a time",
    "[mass] / [length] / [time] ** 2": "a pressure",
    "[length] ** 2 / [time]": "a diffusivity (length^2/time)",
    "[mass] / [length] ** 2 / [time]": "a friction coefficient (pressure*time/length)",
    "[length] * [time] / [mass]": "a sensitivity (length/(pressure*time))",
    "[mass] / [length] ** 2 / [time] ** 2": "a stiffness gradient (pressure/length)",
}


class UnitError(ValueError):
    pass


@lru_cache(maxsize=1)
def registry():
    """pint's registry, its parsed definitions cached on disk by pint (~/.cache/pint): parsing
    them takes 0.5 s of every command, reading the cache 0.04 s. Without a usable cache
    folder (read-only, damaged) the definitions are parsed as before."""
    import pint
    try:
        return pint.UnitRegistry(cache_folder=":auto:")
    except Exception:
        return pint.UnitRegistry()


def dimension_name(unit: str) -> str:
    ureg = registry()
    dim = str(ureg.Quantity(1.0, unit).dimensionality)
    return DIMENSION_NAMES.get(dim, f"a quantity in {unit}")


def to_internal(value, unit: str | None) -> float:
    """Convert a config value to a float in `unit` (None: dimensionless)."""
    if isinstance(value, bool):
        raise UnitError("expected a number, got a boolean")
    if unit is None:
        try:
            out = float(value)
        except (TypeError, ValueError, OverflowError):
            raise UnitError(f"expected a number, got {value!r}") from None
        if not math.isfinite(out):
            raise UnitError(f"expected a finite number, got {value!r}")
        return out
    if isinstance(value, (int, float)):
        if value == 0 and math.isfinite(value):
            return 0.0
        raise UnitError(f"expected {dimension_name(unit)} with its unit, e.g. \"{value} {unit}\", got the bare number {value}")
    if not isinstance(value, str):
        raise UnitError(f"expected {dimension_name(unit)}, got {value!r}")
    ureg = registry()
    import pint
    try:
        q = ureg.Quantity(value.strip())
    except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError) as exc:
        raise UnitError(f"expected {dimension_name(unit)}, got {value!r} ({exc}){_suggestion(value, unit)}") from None
    except Exception:
        raise UnitError(f"expected {dimension_name(unit)}, got {value!r}{_suggestion(value, unit)}") from None
    if not isinstance(q, pint.Quantity):
        q = ureg.Quantity(float(q), "")
    _check_unit_scale(value, unit)
    try:
        out = float(q.to(unit).magnitude)
    except pint.errors.DimensionalityError:
        raise UnitError(f"expected {dimension_name(unit)}, got \"{value}\"{_suggestion(value, unit)}") from None
    except (OverflowError, ValueError, TypeError, ZeroDivisionError, ArithmeticError):
        raise UnitError(f"expected {dimension_name(unit)}, got {value!r}, which is not a finite number") from None
    if not math.isfinite(out):
        raise UnitError(f"expected {dimension_name(unit)}, got {value!r}, which is not a finite number")
    return out


_LEADING_NUMBER = re.compile(r"^\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _check_unit_scale(value: str, unit: str) -> None:
    """Refuse a unit whose own scale is 0, infinite or NaN ("um*0", "kPa*1e400"): it would
    turn every value it multiplies into 0 or inf, and "3 um*0" is not "0 um" written oddly.
    The unit is what follows the leading number, evaluated on its own."""
    m = _LEADING_NUMBER.match(value)
    rest = value[m.end():].strip() if m else value.strip()
    if not rest:
        return
    import pint
    try:
        scale = float(registry().Quantity(rest).to_base_units().magnitude)
    except (pint.errors.DimensionalityError, pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError):
        return      # a unit of another dimension or a misspelling: the caller's messages say so
    except (OverflowError, ValueError, TypeError, ZeroDivisionError, ArithmeticError, AttributeError):
        scale = math.nan
    if scale == 0.0 or not math.isfinite(scale):
        raise UnitError(f"expected {dimension_name(unit)}, got {value!r}: its unit {rest!r} has the scale "
                        f"{scale:g}; a unit must be a finite, non-zero multiple of {unit}")


# the units a config of this tool uses; a misspelt or mis-cased one is matched against these
COMMON_UNITS = ("Pa", "kPa", "MPa", "GPa", "mPa", "nm", "um", "mm", "cm", "m", "ms", "s", "min", "h", "hour", "day",
                "pN", "nN", "uN", "mN", "N")


def _suggestion(value: str, unit: str) -> str:
    """'; did you mean "2.5 kPa"?' when fixing the case (or a near spelling) of the unit
    names in `value` gives a quantity of the expected dimension; '' otherwise."""
    import difflib
    import itertools
    import re
    ureg = registry()
    tokens = list(dict.fromkeys(re.findall(r"[A-Za-zµμ]+", value)))
    if not tokens or len(tokens) > 4:
        return ""
    options = []
    for tok in tokens:
        same = [c for c in COMMON_UNITS if c.lower() == tok.lower()]
        near = difflib.get_close_matches(tok, COMMON_UNITS, n=2, cutoff=0.6)
        options.append(list(dict.fromkeys(([tok] if tok in COMMON_UNITS else []) + same + near)) or [tok])
    fits = []
    for combo in itertools.product(*options):
        fixed = value
        for tok, rep in zip(tokens, combo):
            fixed = re.sub(rf"(?<![A-Za-z]){re.escape(tok)}(?![A-Za-z])", rep, fixed)
        if fixed == value or fixed in fits:
            continue
        try:
            ureg.Quantity(fixed.strip()).to(unit)
        except Exception:
            continue
        fits.append(fixed.strip())
    if not fits:
        return ""
    return "; did you mean " + " or ".join(f'"{f}"' for f in fits[:2]) + "?"


def with_unit(value: float, unit: str | None) -> str | float:
    """An internal value written back with its unit (for config.resolved.yaml)."""
    if unit is None:
        return value
    return f"{value:.10g} {unit}"
