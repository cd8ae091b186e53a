"""The resolved config's plain sections, typed: one frozen object per section.

`settings(cfg).time.order` instead of `cfg["time"].get("order", 2)`: each field's type and
default come from the schema's Param table (cellmig/config/schema.py), the one place a
default is written. A resolved config has every key already; a config built by hand (a
test, a benchmark, a plugin's scene) gets the table's default for a key it leaves out.

The config itself stays the plain dict that is written to config.resolved.yaml, hashed for
provenance, and varied by sweeps, fits and the accuracy's companion runs; these objects are
read-only views of it, made where a section is read.
"""
from __future__ import annotations

from dataclasses import make_dataclass
from functools import lru_cache

from .schema import SCHEMA, Param

# the sections whose parameters are fixed (no `type:` choosing a registered class)
PLAIN = ("discretisation", "time", "solver", "accuracy", "output")

_CAST = {"float": float, "int": int, "bool": bool, "str": str}


@lru_cache(maxsize=None)
def _section_class(section: str):
    params = SCHEMA[section]
    return make_dataclass(section.capitalize(), [(k, object) for k in params], frozen=True)


def _typed_value(p: Param, v):
    if v is None:
        return None
    if isinstance(v, (dict, list)):
        return type(v)(v)       # a copy: the schema's default is not the reader's to change
    cast = _CAST.get(p.kind)
    return cast(v) if cast is not None else v


def section(cfg: dict, name: str):
    """The frozen, typed view of the plain section `name` of `cfg`."""
    return typed_section(name, cfg.get(name) or {})


def typed_section(name: str, values: dict):
    """The frozen, typed view of `values` (a config's section `name`, whole or in part)."""
    params = SCHEMA[name]
    typed = {k: _typed_value(p, values.get(k, p.default)) for k, p in params.items()}
    return _section_class(name)(**typed)


class Settings:
    """Every plain section of a config, typed: `settings(cfg).solver.snes_rtol`."""

    __slots__ = PLAIN

    def __init__(self, cfg: dict):
        for name in PLAIN:
            object.__setattr__(self, name, section(cfg, name))

    def __setattr__(self, name, value):
        raise AttributeError("settings are read-only: change the config and read them again")


def settings(cfg: dict) -> Settings:
    return Settings(cfg)
