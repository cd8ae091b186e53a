"""Configs: YAML with units → a validated, resolved dict in internal units."""
from __future__ import annotations

import importlib
import os

import yaml

from .schema import SCHEMA, ConfigError, json_schema, resolve, with_units  # noqa: F401
from .yamlio import YAMLError, dump, load, read_text

SET_MARK = "--set"


def _set_path(data: dict, dotted: str, value, lines: dict):
    keys = dotted.split(".")
    cur = data
    for k in keys[:-1]:
        nxt = cur.get(k)
        if nxt is None:
            nxt = cur[k] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(SET_MARK, None, dotted, f"{k} is not a section")
        cur = nxt
    cur[keys[-1]] = value
    # the value replaces the config's: its keys (a mapping given whole) are --set's, none the file's
    for k in [k for k in lines if k.startswith(dotted + ".")]:
        del lines[k]
    for p in _dotted_paths(dotted, value):
        lines[p] = None
        lines.setdefault("__set__", set()).add(p)


def _dotted_paths(dotted: str, value):
    yield dotted
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        yield from _dotted_paths(f"{dotted}.{k}", v)


def parse_set(item: str):
    if "=" not in item:
        raise ConfigError(SET_MARK, None, item, "expected KEY=VALUE, e.g. model.material.mu='5 kPa'")
    key, _, raw = item.partition("=")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


class PluginRefused(ConfigError):
    """A config names a plugin module the user has not allowed (cellmig/config/trust.py)."""


def import_plugins(modules, lines, filename, trusted=False):
    """Import a config's plugin modules. Each must be allowed first (cellmig.config.trust: an installed
    plugin package, or --allow-plugin), unless `trusted` (the user named them on the command
    line): a module refused is never imported, and the first refusal is the error."""
    from cellmig.config import trust
    for i, mod in enumerate(modules or []):
        why = None if trusted or not isinstance(mod, str) else trust.refusal(mod)
        if why is not None:
            raise PluginRefused(filename, lines.get(f"plugins.{i}") or lines.get("plugins"), f"plugins.{i}", why)
    for i, mod in enumerate(modules or []):
        try:
            importlib.import_module(mod)
        except Exception as exc:
            hint = ""
            top = str(mod).split(".")[0]
            if isinstance(exc, ModuleNotFoundError) and (os.path.exists(top + ".py") or os.path.isdir(top)):
                hint = ("; cellmig does not import from the current directory: name it in PYTHONPATH "
                        "(PYTHONPATH=. cellmig ...) or install it")
            raise ConfigError(filename, lines.get(f"plugins.{i}") or lines.get("plugins"), f"plugins.{i}",
                              f"cannot import plugin module {mod!r}: {type(exc).__name__}: {exc}{hint}") from None


def load_builtins() -> None:
    """Import the built-in physics and shapes so that their decorators register them."""
    import cellmig.materials  # noqa: F401
    import cellmig.physics  # noqa: F401
    import cellmig.domains  # noqa: F401
    from cellmig.registries import WRITERS
    if not WRITERS.is_registered("vtk"):
        from cellmig.core.output import VTKSeries
        WRITERS.register("vtk")(VTKSeries)


def load_config(path: str | None, sets=()) -> tuple[dict, str]:
    """Validated config from a file (None: the default scene) with --set overrides."""
    cfg, text, _ = load_with_given(path, sets)
    return cfg, text


def load_with_given(path: str | None, sets=()) -> tuple[dict, str, frozenset]:
    """load_config, and beside the config the keys the file and the --set items wrote: the
    discretisation a user gives wins over the accuracy's choice (cellmig/accuracy/choice.py)."""
    load_builtins()
    if path is None:
        filename, text, base = "<default scene>", "", os.getcwd()
    else:
        filename = path
        if not os.path.exists(path):
            raise ConfigError(path, None, "", "no such config file")
        if os.path.isdir(path):
            raise ConfigError(path, None, "", "is a folder, not a config file")
        try:
            text = read_text(path)      # a regular file of bounded size (yamlio.MAX_BYTES)
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(path, None, "", f"cannot read: {exc}") from None
        base = os.path.dirname(os.path.abspath(path))
    try:
        data, lines = load(text, filename)
    except YAMLError as exc:
        raise ConfigError(exc.filename, exc.line, "", exc.message) from None
    for item in sets:
        k, v = parse_set(item) if isinstance(item, str) else item
        _set_path(data, k, v, lines)
    import_plugins(data.get("plugins") if isinstance(data.get("plugins"), list) else [], lines, filename)
    cfg = resolve(data, lines, filename, base)
    from cellmig.accuracy import DEFAULT_SCENE_TARGET, given_keys
    if path is None and "target" not in (data.get("accuracy") or {}):
        # the default scene asks for an accuracy (docs/accuracy.md); the paper's scheme is
        # configs/homogeneous_paper_scheme.yaml, `--set accuracy.target=null` the schema's defaults
        cfg["accuracy"]["target"] = DEFAULT_SCENE_TARGET
    return cfg, text, frozenset(given_keys(data))


def resolved_yaml(cfg: dict) -> str:
    return "# cellmig: the resolved config (defaults filled in, units explicit)\n" + dump(with_units(cfg))
