"""The term checker for plugin authors: `cellmig check TYPE` and `assert_type_tangents`.

Builds every term a registered type takes part in (on the default scene, with that type
substituted, for each reduction it applies to), and compares each g-block with central
differences of its f's at random admissible states — internal variables included.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.termcheck import check_term, random_state
from cellmig.core.terms import UndeclaredCoupling
from cellmig.config import load_builtins
from cellmig.registries import ALL

DEFAULTS = {"materials": "material", "reductions": "reduction", "tractions": "traction",
            "flow_rules": "flow_rule", "substrates": "substrate"}


def _find(name):
    load_builtins()
    hits = [(kind, reg) for kind, reg in ALL.items() if kind in DEFAULTS and name in reg]
    if not hits:
        other = [kind for kind, reg in ALL.items() if name in reg]
        if other:
            raise KeyError(f"{name!r} is one of the {other[0]}: it has no terms to check (`cellmig check` "
                           f"compares the tangents of {', '.join(sorted(DEFAULTS))})")
        raise KeyError(f"no registered type {name!r} (see `cellmig plugins`)")
    return hits[0]


def _switch_on(spec: dict, cls, where: str, switched: list) -> dict:
    """A parameter that must be ≥ 0 and is 0 by default is taken for an on/off switch
    (γ = 0 leaves the durotactic term out, ξ = 0 the stiffness part of the propulsion):
    give it its `example` value (else 1), so that the terms it switches on are checked."""
    for p in cls.params:
        if p.kind == "float" and p.minimum == 0.0 and not p.exclusive_minimum and spec.get(p.name) == 0.0:
            spec[p.name] = p.example if p.example is not None else 1.0
            switched.append(f"{where}.{p.name} = {spec[p.name]:g}")
    return spec


def terms_of(name: str, dims=(1, 2, 3), switched: list | None = None):
    """(dim, term) pairs for every term built with `name` in the default model, with every
    part's off-by-default parameters switched on (listed in `switched`)."""
    from cellmig.config import load_config
    from cellmig.model.parts import build_parts, terms_for
    kind, reg = _find(name)
    cls = reg.get(name)
    switched = [] if switched is None else switched
    out = []
    from cellmig.config.schema import DEFAULT_REDUCTION
    for dim in dims:
        red = DEFAULT_REDUCTION[dim]
        if kind == "reductions" and getattr(cls, "dim", dim) != dim:
            continue
        cfg, _ = load_config(None)
        model = cfg["model"]
        model["reduction"] = {"type": name if kind == "reductions" else red}
        key = DEFAULTS[kind]
        model[key] = {"type": name, **{p.name: p.default if p.default is not None else p.example for p in cls.params}}
        if kind != "substrates":
            model["substrate"] = {"type": "linear", "E0": 20.0, "gradient": 0.0575, "x0": 0.0, "axis": 0}
        here = []
        for part, spec in model.items():
            if isinstance(spec, dict) and "type" in spec and part != "reduction":
                part_cls = {"material": "materials", "traction": "tractions", "flow_rule": "flow_rules",
                            "substrate": "substrates"}[part]
                _switch_on(spec, ALL[part_cls].get(spec["type"]), part, here)
        switched += [w for w in here if w not in switched]
        parts = build_parts(model)
        out += [(dim, t) for t in terms_for(parts, free_region="free boundary")]
    return out


def reduction_for(name: str, dim: int):
    """The reduction the check of `name` uses in `dim` dimensions: `name` itself if it is
    one, else the default reduction of that dimension."""
    from cellmig.config.schema import DEFAULT_REDUCTION
    from cellmig.registries import REDUCTIONS
    kind, _ = _find(name)
    return REDUCTIONS.get(name if kind == "reductions" else DEFAULT_REDUCTION[dim])()


def check_type(name: str, dims=None, seed: int = 0, rtol: float = 1e-5):
    """(ok, report text) for all terms of a registered type."""
    dims = dims or (1, 2, 3)
    rng = np.random.default_rng(seed)
    lines, ok = [], True
    switched = []
    try:
        pairs = terms_of(name, dims, switched)
    except Exception as exc:
        return False, f"cannot build the terms of {name!r}: {exc}"
    if switched:
        lines.append("switched on for the check (0 by default, which leaves their terms out): " + ", ".join(switched))
    for dim, term in pairs:
        red = reduction_for(name, dim)
        fields = {f.name: f.ncomp for f in red.fields(1)}
        s = red.admissible_state(random_state(fields, dim, rng, X_scale=100.0))
        s.dt = 1800.0      # steps comparable to relaxation times, so rate-dependent tangents count
        for k, shape in getattr(term, "internal_variables", {}).items():
            h = 0.05 * rng.standard_normal(s.shape + tuple(shape))
            if len(shape) == 2 and shape[0] == shape[1]:
                h = 0.5 * (h + np.swapaxes(h, -1, -2))        # symmetric tensors stay symmetric
            s.internal[k] = h
        try:
            reports = check_term(term, s, rtol=rtol)
        except UndeclaredCoupling as exc:
            ok = False
            lines.append(f"FAIL {dim}D {type(term).__name__}: {exc}")
            continue
        bad = [r for r in reports if not r.ok]
        ok &= not bad
        lines.append(f"{'FAIL' if bad else 'ok  '} {dim}D {type(term).__name__}: {len(reports)} blocks"
                     + "".join(f"\n       {r}" for r in bad))
    return ok, "\n".join(lines)


def assert_type_tangents(name: str, dims=None):
    """For an author's pytest: fails with the wrong blocks named and by how much."""
    ok, report = check_type(name, dims)
    assert ok, report
    return report
