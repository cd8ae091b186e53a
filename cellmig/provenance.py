"""Where a run's results came from: the code that made them and the config they used.

`fingerprint(cfg)` is what a sweep compares before skipping a point: the SHA-256 of the
resolved config (every default filled in, units explicit), the cellmig version and git
revision, and for every typed section the package (distribution) and version that supplied
its type — or, for a module named in `plugins:` that no package installs, the SHA-256 of
its source file. Two runs with equal fingerprints ran the same model with the same code.
"""
from __future__ import annotations

import hashlib
import importlib
import sys
from functools import lru_cache
from importlib import metadata

import cellmig

# typed sections of the config and the registry each one's `type:` is looked up in
TYPED_SECTIONS = ("model.reduction", "model.material", "model.traction", "model.flow_rule", "model.substrate")


def config_sha256(resolved_text: str) -> str:
    return hashlib.sha256(resolved_text.encode("utf-8")).hexdigest()


@lru_cache(maxsize=1)
def _packages_of_modules() -> dict:
    try:
        return metadata.packages_distributions()
    except Exception:  # pragma: no cover - very old importlib.metadata
        return {}


def _file_sha256(module_name: str) -> str | None:
    mod = sys.modules.get(module_name)
    if mod is None:
        try:
            mod = importlib.import_module(module_name)
        except Exception:
            return None
    path = getattr(mod, "__file__", None)
    if not path:
        return None
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None


def origin_of(cls) -> dict:
    """{module, package, version} of a registered class; a module no installed
    distribution provides gets `source_sha256` of its file instead of a version."""
    module = cls.__module__
    top = module.split(".")[0]
    if top == "cellmig":
        return {"module": module, "package": "cellmig", "version": cellmig.__version__}
    dists = _packages_of_modules().get(top) or []
    for dist in dists:
        try:
            return {"module": module, "package": dist, "version": metadata.version(dist)}
        except metadata.PackageNotFoundError:
            continue
    return {"module": module, "package": None, "version": None, "source_sha256": _file_sha256(module)}


def _section(cfg, dotted):
    cur = cfg
    for k in dotted.split("."):
        cur = (cur or {}).get(k)
    return cur


def type_origins(cfg: dict) -> dict:
    """section -> {type, module, package, version} for every typed section and the writer."""
    from cellmig.registries import FLOW_RULES, MATERIALS, REDUCTIONS, SUBSTRATES, TRACTIONS, WRITERS
    regs = dict(zip(TYPED_SECTIONS, (REDUCTIONS, MATERIALS, TRACTIONS, FLOW_RULES, SUBSTRATES)))
    out = {}
    for sec, reg in regs.items():
        spec = _section(cfg, sec)
        if not spec:
            continue
        out[sec] = {"type": spec["type"], **origin_of(reg.get(spec["type"]))}
    writer = (cfg.get("output") or {}).get("writer")
    if writer:
        out["output.writer"] = {"type": writer, **origin_of(WRITERS.get(writer))}
    return out


def _version_of(origin: dict) -> str:
    if origin.get("package"):
        return f"{origin['package']} {origin['version']}"
    return f"{origin['module']} (file sha256 {str(origin.get('source_sha256'))[:12]})"


def fingerprint(cfg: dict, resolved_text: str) -> dict:
    from cellmig.runner import git_revision
    return {"config_sha256": config_sha256(resolved_text), "cellmig": cellmig.__version__, "git": git_revision(),
            "plugins": {sec: _version_of(o) for sec, o in type_origins(cfg).items()}}


def fingerprint_changes(old: dict, new: dict) -> list[str]:
    """What differs between two fingerprints, code first (the config is compared by the caller)."""
    out = []
    for key in ("cellmig", "git"):
        if old.get(key) != new.get(key):
            out.append(f"{key} {old.get(key)} -> {new.get(key)}")
    po, pn = old.get("plugins") or {}, new.get("plugins") or {}
    for sec in sorted(set(po) | set(pn)):
        if po.get(sec) != pn.get(sec):
            out.append(f"{sec} from {po.get(sec)} -> {pn.get(sec)}")
    return out


def flatten(d, prefix="") -> dict:
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def config_changes(old: dict, new: dict) -> list[str]:
    """Dotted keys whose values differ between two resolved configs (as written, with units)."""
    a, b = flatten(old), flatten(new)
    return [f"{k}: {a.get(k, '(absent)')} -> {b.get(k, '(absent)')}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]
