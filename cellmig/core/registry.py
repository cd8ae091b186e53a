"""Registries of named, parameterised types, filled by built-ins and by entry points.

A registered class carries its parameter table (`params`: a tuple of `Param`, with units,
ranges, defaults), so a config is validated per `type:` and `cellmig plugins` can print
what each type takes. Built-ins register with the `register` decorator when their module
is imported. Third-party packages register through the entry-point group of a registry
(e.g. `cellmig.materials`); entry points are loaded lazily, the first time a registry is
listed or a name is missing, in sorted order, so every MPI rank sees the same registry. A
plugin that fails to import is recorded with its error and reported; the run goes on
without it unless the config asks for one of its types.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Iterable

PLUGIN_API_VERSION = 1


@dataclass(frozen=True)
class Param:
    name: str
    unit: str | None = None          # internal unit of the value (μm, s, nN, kPa) or None
    default: Any = None              # None with required=True: must be given
    minimum: float | None = None
    maximum: float | None = None
    doc: str = ""
    required: bool = False
    choices: tuple | None = None
    kind: str = "float"              # float | int | bool | str | vector | expr | path | list
    #                                  (expr: a formula of the position x, y, z in μm, checked finite on the domain)
    exclusive_minimum: bool = False
    example: Any = None              # a valid value for required parameters (term checker, docs)

    def describe(self) -> dict:
        d = {"name": self.name, "kind": self.kind, "doc": self.doc}
        if self.unit:
            d["unit"] = self.unit
        if not self.required:
            d["default"] = self.default
        for k in ("minimum", "maximum", "choices"):
            if getattr(self, k) is not None:
                d[k] = getattr(self, k)
        return d


class UnknownType(KeyError):
    def __init__(self, registry: "Registry", name: str, hint: str):
        super().__init__(name)
        self.registry, self.name, self.hint = registry, name, hint

    def __str__(self):
        return self.hint


@dataclass
class Entry:
    name: str
    cls: type
    source: str = "built-in"


class Registry:
    def __init__(self, kind: str, group: str):
        self.kind = kind            # e.g. "material"
        self.group = group          # entry-point group, e.g. "cellmig.materials"
        self._entries: dict[str, Entry] = {}
        self._loaded = False
        self.errors: dict[str, str] = {}       # entry-point name -> error
        self.providers: dict[str, str] = {}    # entry-point name -> distribution

    def register(self, name: str, source: str = "built-in"):
        def deco(cls):
            if name in self._entries and self._entries[name].cls is not cls:
                raise ValueError(f"{self.kind} type {name!r} is registered twice "
                                 f"({self._entries[name].source} and {source})")
            cls.type_name = name
            if not hasattr(cls, "params"):
                cls.params = ()
            self._entries[name] = Entry(name, cls, source)
            return cls
        return deco

    def _iter_entry_points(self) -> Iterable[metadata.EntryPoint]:
        eps = metadata.entry_points()
        sel = eps.select(group=self.group) if hasattr(eps, "select") else eps.get(self.group, [])
        return sorted(sel, key=lambda e: (e.name, e.value))

    def load_entry_points(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        for ep in self._iter_entry_points():
            dist = getattr(getattr(ep, "dist", None), "name", None) or "an unknown package"
            self.providers[ep.name] = dist
            if ep.name in self._entries:
                continue
            try:
                obj = ep.load()
                api = getattr(obj, "plugin_api", PLUGIN_API_VERSION)
                if api != PLUGIN_API_VERSION:
                    raise RuntimeError(f"written for cellmig plugin API {api}; this cellmig has API "
                                       f"{PLUGIN_API_VERSION}")
                if isinstance(obj, type):
                    self.register(ep.name, source=dist)(obj)
            except Exception as exc:  # a broken plugin must not take the others down
                self.errors[ep.name] = f"{type(exc).__name__}: {exc}"
                warnings.warn(f"cellmig: {self.kind} plugin {ep.name!r} from {dist} failed to load: {exc}",
                              RuntimeWarning, stacklevel=2)

    def is_registered(self, name: str) -> bool:
        """Registered already (entry points not consulted)."""
        return name in self._entries

    def names(self) -> list[str]:
        self.load_entry_points()
        return sorted(self._entries)

    def entry(self, name: str) -> Entry:
        if name not in self._entries:
            self.load_entry_points()
        if name in self._entries:
            return self._entries[name]
        if name in self.errors:
            raise UnknownType(self, name, f"{self.kind} type {name!r} is provided by "
                              f"{self.providers.get(name)}, which failed to load: {self.errors[name]}")
        source = uninstalled_provider(self.group, name)
        if source is not None:
            raise UnknownType(self, name, f"{self.kind} type {name!r} is provided by the package "
                              f"{source}, which is not installed")
        import difflib
        close = difflib.get_close_matches(name, list(self._entries), n=1)
        hint = f"unknown {self.kind} type {name!r}"
        hint += f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(sorted(self._entries))}"
        raise UnknownType(self, name, hint)

    def get(self, name: str) -> type:
        return self.entry(name).cls

    def __contains__(self, name: str) -> bool:
        try:
            self.entry(name)
            return True
        except UnknownType:
            return False

    def describe(self) -> list[dict]:
        out = []
        for n in self.names():
            e = self._entries[n]
            d = {"type": n, "source": e.source, "doc": (e.cls.__doc__ or "").strip().split("\n")[0],
                 "params": [p.describe() for p in e.cls.params]}
            if hasattr(e.cls, "describe_type"):      # what a kind declares besides parameters
                d.update(e.cls.describe_type())
            out.append(d)
        return out


# -- packages not installed, named by their own metadata ---------------------------------
_plugin_sources: list[str] = []


def set_plugin_sources(dirs) -> None:
    """Folders holding plugin packages' sources (one sub-folder with a pyproject.toml each)."""
    _plugin_sources[:] = list(dirs)


def uninstalled_provider(group: str, name: str) -> str | None:
    """'package (pip install FOLDER)' for the plugin source whose pyproject.toml declares
    `name` in the entry-point `group`; None if none does. Searched: CELLMIG_PLUGIN_PATH
    (os.pathsep-separated), then the folders of set_plugin_sources."""
    import os
    import tomllib
    dirs = [d for d in os.environ.get("CELLMIG_PLUGIN_PATH", "").split(os.pathsep) if d] + _plugin_sources
    for base in dirs:
        if not os.path.isdir(base):
            continue
        for sub in sorted(os.listdir(base)):
            path = os.path.join(base, sub, "pyproject.toml")
            if not os.path.isfile(path):
                continue
            try:
                with open(path, "rb") as fh:
                    project = tomllib.load(fh).get("project", {})
            except (OSError, tomllib.TOMLDecodeError):
                continue
            if name in project.get("entry-points", {}).get(group, {}):
                folder = os.path.relpath(os.path.join(base, sub))
                folder = folder if not folder.startswith("..") else os.path.join(base, sub)
                return f"{project.get('name', sub)} (pip install ./{folder})" if not os.path.isabs(folder) \
                    else f"{project.get('name', sub)} (pip install {folder})"
    return None
