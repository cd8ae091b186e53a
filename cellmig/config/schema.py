"""The config schema: sections of parameters with units, ranges and defaults, and typed
sub-sections (`type:` + that type's own parameter table from its registry).

`resolve(data, lines, filename, base_dir)` validates a loaded YAML mapping and returns
the resolved config in internal units; every error is a ConfigError that names the
file, the line, the dotted path and what was expected. Nothing here builds a mesh or a
PETSc object, so a bad config fails in well under a second.
"""
from __future__ import annotations

import copy
import math
import difflib
import os

from cellmig.core.registry import Param, UnknownType
from cellmig.domains import domain_of
from cellmig.registries import DOMAINS, FLOW_RULES, MATERIALS, REDUCTIONS, SUBSTRATES, TRACTIONS

from .units import UnitError, to_internal, with_unit
from .yamlio import check_regular_file

# a data file a config names (a substrate's profile or image, a mesh file): a regular file of
# at most this size, which holds a 3D image of 250 million float32 values
DATA_FILE_LIMIT = 1_000_000_000


class ConfigError(ValueError):
    def __init__(self, filename, line, path, message):
        self.filename, self.line, self.path, self.message = filename, line, path, message
        loc = f"{filename}:{line}" if line else f"{filename}"
        super().__init__(f"{loc}: {path}: {message}" if path else f"{loc}: {message}")


class ConfigErrors(ConfigError):
    """Every error of one config, in file order; str() is one line per error."""
    def __init__(self, errors):
        def key(e):
            return (e.filename != "--set", e.line or 0)
        self.errors = sorted(errors, key=key)
        first = self.errors[0]
        super().__init__(first.filename, first.line, first.path, first.message)
        self.args = ("\n".join(str(e) for e in self.errors),)

    def __str__(self):
        return self.args[0]


class Typed:
    """A sub-section picked by `type:` from a registry; `common`: parameters every type of
    the section takes besides its own (a domain's leading edges and symmetry planes)."""
    def __init__(self, registry, default_type, doc="", common=None):
        self.registry, self.default_type, self.doc = registry, default_type, doc
        self.common = dict(common or {})

    def params_of(self, cls) -> list:
        return list(cls.params) + list(self.common.values())


DEFAULT_REDUCTION = {1: "strip", 2: "membrane", 3: "solid"}
POS = dict(minimum=0.0, exclusive_minimum=True)

SCHEMA = {
    "name": Param("name", None, "homogeneous substrate, strip", kind="str", doc="a name for the scene"),
    "description": Param("description", None, "", kind="str", doc="free text"),
    "plugins": Param("plugins", None, [], kind="list",
                     doc="modules to import before the run (each may register new types): those of installed "
                         "cellmig plugin packages, any other only with --allow-plugin NAME on the command line"),
    "domain": Typed(DOMAINS, "interval", "shape of the monolayer (a registered domain type)", common={
        "leading_edges": Param("leading_edges", None, None, kind="list",
                               doc="boundary regions where p = outward normal (default by shape)"),
        "symmetry": Param("symmetry", None, None, kind="list",
                          doc="boundary regions with u·n = p·n = 0 (default by shape, e.g. the long sides of a rectangle; [] for none)"),
    }),
    "model": {
        "reduction": Typed(REDUCTIONS, None, "kinematic reduction (default by domain dimension)"),
        "material": Typed(MATERIALS, "neo_hookean", "material law of the cell continuum"),
        "height": Param("height", "um", 6.0, doc="initial monolayer height h0", **POS),
        "traction": Typed(TRACTIONS, "linear_stiffness", "friction and propulsion law"),
        "flow_rule": Typed(FLOW_RULES, "diffusion_durotaxis", "polarisation flow rule"),
        "substrate": Typed(SUBSTRATES, "uniform", "substrate stiffness field E_s(x)"),
        "mechanics": Param("mechanics", None, True, kind="bool",
                           doc="false: polarisation alone on the fixed domain (a verification mode)"),
    },
    "discretisation": {
        "degree": Param("degree", None, 1, kind="int", choices=(1, 2), doc="Lagrange degree of u and p"),
        "pressure_degree": Param("pressure_degree", None, None, kind="int", choices=(1, 2),
                                 doc="degree of Π in the solid (default: the reduction's)"),
        "quadrature_degree": Param("quadrature_degree", None, None, kind="int", minimum=1, maximum=12,
                                   doc="exact degree of the quadrature (default 2 × the highest field degree; run.json → resolved_defaults has the value used)"),
    },
    "time": {
        "end": Param("end", "s", 28800.0, doc="end time", **POS),
        "dt": Param("dt", "s", 60.0, doc="time step (initial step when adaptive)", **POS),
        "method": Param("method", None, "beuler", kind="str", choices=("beuler", "bdf", "cn", "theta"),
                        doc="backward Euler (the paper's), BDF, Crank–Nicolson, θ-method"),
        "order": Param("order", None, 2, kind="int", minimum=1, maximum=6, doc="BDF order"),
        "theta": Param("theta", None, 0.5, minimum=0.0, maximum=1.0, doc="θ of the θ-method"),
        "adaptive": Param("adaptive", None, False, kind="bool", doc="adaptive step control (-ts_adapt_type basic)"),
        "atol": Param("atol", None, 1e-4, doc="absolute local error tolerance (solution units)", **POS),
        "rtol": Param("rtol", None, 1e-4, doc="relative local error tolerance", **POS),
        "dt_min": Param("dt_min", "s", None, doc="smallest step after cut-backs (default dt·1e-6; run.json → resolved_defaults has the value used)", **POS),
        "dt_max": Param("dt_max", "s", None, doc="largest adaptive step", **POS),
        "grading": Param("grading", None, 1.0, minimum=1.0, maximum=4.0,
                         doc="fixed steps graded towards t = 0: the first grading_span is stepped at "
                             "t_k = span*(k/m)^grading, m = round(grading*span/dt), so that the last graded step is "
                             "about dt (1: uniform steps; the polarisation jumps at t = 0)"),
        "grading_span": Param("grading_span", "s", None, doc="the graded start (default: end/8)", **POS),
    },
    "solver": {
        "line_search": Param("line_search", None, "auto", kind="str", choices=("auto", "bt", "basic", "l2", "cp"),
                             doc="Newton line search (basic = none; auto: bt, and none where Newton keeps its "
                                 "Jacobian across iterations, 3D direct solves: docs/solvers.md)"),
        "snes_rtol": Param("snes_rtol", None, 1e-10, doc="Newton relative tolerance", **POS),
        "snes_atol": Param("snes_atol", None, 1e-10, doc="Newton absolute tolerance", **POS),
        "snes_max_it": Param("snes_max_it", None, 25, kind="int", minimum=1, maximum=10000, doc="Newton iterations per step"),
        "update_tolerance": Param("update_tolerance", None, None, minimum=0.0, exclusive_minimum=True, maximum=0.1,
                                  doc="BDF steps: Newton stops when its update (scaled by its contraction) is below "
                                      "this fraction of each field's size, with the Jacobian and its factorisation "
                                      "kept across steps while Newton contracts (core/newton.py; docs/solvers.md); "
                                      "unset: PETSc's SNES to snes_rtol/snes_atol, except under accuracy.target, "
                                      "which sets 1e-4 of the target"),
        "petsc_options": Param("petsc_options", None, {}, kind="dict",
                               doc="PETSc options, e.g. {ksp_type: gmres}; a viewer's file is a relative name in the run "
                                   "folder (ksp_view: ':ksp.txt'); options that start programs, import code or read "
                                   "other files (debugger, python, options_file) only on the command line"),
    },
    "accuracy": {
        "target": Param("target", None, None, minimum=0.0, exclusive_minimum=True, maximum=0.5,
                        doc="requested relative error of what the run reports (edges, centroid, sigma_xx max, final profile): "
                            "cellmig chooses the degree, cells, time step and Newton's update tolerance the config does not give (the default scene: 1e-3)"),
        "estimate": Param("estimate", None, None, kind="bool",
                          doc="estimate the error of the reported quantities by companion runs on coarsened and "
                              "refined discretisations (run.json -> error_estimate); default: on for 1D scenes and "
                              "whenever a target is given"),
        "samples": Param("samples", None, 8, kind="int", minimum=2, maximum=1000,
                         doc="report times k*end/samples at which the series are compared"),
    },
    "output": {
        "every": Param("every", None, 20, kind="int", minimum=1, maximum=10**9, doc="write fields every N steps (and the last)"),
        "fields": Param("fields", None, True, kind="bool", doc="write the field series"),
        "writer": Param("writer", None, "vtk", kind="str",
                        doc="registered output writer of the field series (vtk: .pvd + .vtu/.pvtu)"),
        "checkpoint_every": Param("checkpoint_every", None, 100, kind="int", minimum=0, maximum=10**9,
                                  doc="checkpoint every N steps (0: only at the end)"),
        "profile_points": Param("profile_points", None, 201, kind="int", minimum=2, maximum=100000,
                                doc="points of profile.csv (2D/3D)"),
        "figures": Param("figures", None, True, kind="bool", doc="write PNG figures at the end"),
    },
}


# -- one converter per parameter kind: (resolver, param, value) -> internal value --------------

def _float(r, p, v):
    return to_internal(v, p.unit)


def _int(r, p, v):
    if isinstance(v, bool) or not isinstance(v, int):
        raise UnitError(f"expected a whole number, got {v!r}")
    if abs(v) > 2**31 - 1:
        raise UnitError(f"{v} is too large")
    return v


def _bool(r, p, v):
    if not isinstance(v, bool):
        raise UnitError(f"expected true or false, got {v!r}")
    return v


def _str(r, p, v):
    if not isinstance(v, str):
        raise UnitError(f"expected text, got {v!r}")
    return v


def _expr(r, p, v):
    from cellmig.core.expr import Expression, UnsafeExpression
    _str(r, p, v)
    try:
        Expression(v)
    except UnsafeExpression as exc:
        raise UnitError(str(exc)) from None
    return v


def _path(r, p, v):
    if not isinstance(v, str):
        raise UnitError(f"expected a file path, got {v!r}")
    full = v if os.path.isabs(v) else os.path.normpath(os.path.join(r.base_dir, v))
    if not os.path.exists(full):
        raise UnitError(f"file {v!r} does not exist (looked for {full})")
    try:        # before anything opens it: a FIFO or /dev/zero would never end a read
        check_regular_file(full, DATA_FILE_LIMIT, "data file")
    except OSError as exc:
        raise UnitError(f"file {v!r} {exc}") from None
    return full


def _names(r, p, v):
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise UnitError(f"expected a list of names, got {v!r}")
    return list(v)


def _cells(r, p, v):
    vals = v if isinstance(v, list) else [v]
    if not vals or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in vals):
        raise UnitError(f"expected a positive whole number of cells (or a list of them), got {v!r}")
    if max(vals) > 10_000_000:
        raise UnitError(f"{max(vals)} cells along an axis is more than this tool can mesh")
    return v


def _mapping(r, p, v):
    if not isinstance(v, dict):
        raise UnitError(f"expected a mapping, got {v!r}")
    for k, x in v.items():
        if isinstance(x, (dict, list)):
            raise UnitError(f"option {k!r}: expected a plain value")
    return dict(v)


def _unknown_kind(r, p, v):
    raise UnitError(f"unknown parameter kind {p.kind}")


# kind -> (converter, whether choices and bounds apply)
_KINDS = {"float": (_float, True), "int": (_int, True), "str": (_str, True), "expr": (_expr, True),
          "bool": (_bool, False), "path": (_path, False), "list": (_names, False), "cells": (_cells, False),
          "dict": (_mapping, False)}


def _choice_refusal(p: Param, out) -> str | None:
    if p.choices is None or out in p.choices:
        return None
    close = difflib.get_close_matches(str(out), [str(c) for c in p.choices], n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"expected one of {', '.join(map(str, p.choices))}, got {out!r}{hint}"


def _bound_refusal(p: Param, out, given) -> str | None:
    if not isinstance(out, (int, float)) or isinstance(out, bool):
        return None
    unit = f" {p.unit}" if p.unit else ""
    if p.minimum is not None and ((p.exclusive_minimum and out <= p.minimum) or out < p.minimum):
        op = ">" if p.exclusive_minimum else ">="
        return f"must be {op} {p.minimum:g}{unit}, got {given!r}"
    if p.maximum is not None and out > p.maximum:
        return f"must be <= {p.maximum:g}{unit}, got {given!r}"
    return None



class Resolver:
    """Validates section by section and keeps going after an error, so that one pass names
    every mistake; a value in error resolves to None and the checks that need it are skipped."""
    def __init__(self, lines: dict, filename: str, base_dir: str):
        self.lines, self.filename, self.base_dir = lines, filename, base_dir
        self.errors: list[ConfigError] = []

    def record(self, err: ConfigError):
        self.errors.append(err)
        return None

    def failed(self, *prefixes) -> bool:
        """True if an error was recorded at or under any of these dotted paths."""
        return any(e.path == p or e.path.startswith(p + ".") for e in self.errors for p in prefixes)

    def attempt(self, fn, *args):
        try:
            return fn(*args)
        except ConfigError as exc:
            return self.record(exc)

    def error(self, path, message):
        if path in self.lines.get("__set__", ()):
            return ConfigError("--set", None, path, message)
        line = self.lines.get(path)
        p = path
        while line is None and "." in p:
            p = p.rsplit(".", 1)[0]
            line = self.lines.get(p)
        return ConfigError(self.filename, line, path, message)

    def unknown_key(self, path, key, known):
        close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
        hint = f"; did you mean {close[0]!r}?" if close else f"; expected one of: {', '.join(sorted(known))}"
        return self.error(f"{path}.{key}" if path else key, f"unknown key{hint}")

    # -- values --------------------------------------------------------------------------
    def value(self, p: Param, v, path):
        if v is None:
            if p.required or p.default is not None:   # null only where "none" is a meaning
                raise self.error(path, "a value is required (got null)")
            return None
        convert, checked = _KINDS.get(p.kind, (_unknown_kind, False))
        try:
            out = convert(self, p, v)
        except UnitError as exc:
            raise self.error(path, str(exc)) from None
        if checked:     # a number or a word: its choices and bounds
            why = _choice_refusal(p, out) or _bound_refusal(p, out, v)
            if why:
                raise self.error(path, why)
        return out

    def section(self, schema: dict, data, path):
        if data is None:
            data = {}
        if not isinstance(data, dict):
            self.record(self.error(path, f"expected a mapping of {', '.join(schema)}, got {data!r}"))
            data = {}
        for k in data:
            if k not in schema:
                self.record(self.unknown_key(path, k, schema))
        out = {}
        for k, spec in schema.items():
            sub = f"{path}.{k}" if path else k
            if isinstance(spec, dict):
                out[k] = self.section(spec, data.get(k), sub)
            elif isinstance(spec, Typed):
                out[k] = self.attempt(self.typed, spec, data.get(k), sub)
            elif k in data:
                out[k] = self.attempt(self.value, spec, data[k], sub)
            else:   # defaults are in internal units already
                out[k] = self.attempt(self.default, spec, sub)
        return out

    def missing_type(self, spec: Typed, path, tname, unknown):
        """A section without `type:` whose keys belong to another type: say that type: is
        missing (and which type takes these keys), not that E0 might be E."""
        fits = sorted((n for n in spec.registry.names() if n != tname
                       and set(unknown) <= {p.name for p in spec.params_of(spec.registry.get(n))}),
                      key=lambda n: len(spec.registry.get(n).params))    # the closest fit first
        if not fits:
            return None
        takes = ", ".join(p.name for p in spec.registry.get(tname).params) or "no parameters"
        return self.error(path, f"no type: given, so the default {spec.registry.kind} type {tname!r} applies, which "
                          f"takes {takes}; {', '.join(sorted(unknown))} belong to "
                          f"{' or '.join(repr(f) for f in fits)}: add `type: {fits[0]}`")

    def typed(self, spec: Typed, data, path, default_type=None):
        if data is None:
            data = {}
        if isinstance(data, str):
            data = {"type": data}
        if not isinstance(data, dict):
            raise self.error(path, f"expected a mapping with a type:, got {data!r}")
        if "type" in data and data["type"] is None:
            raise self.error(f"{path}.type", f"expected a {spec.registry.kind} type name, got null")
        tname = data.get("type", default_type or spec.default_type)
        if tname is None:
            return None   # filled in later (the reduction follows the domain)
        if not isinstance(tname, str):
            raise self.error(f"{path}.type", f"expected a {spec.registry.kind} type name, got {tname!r}")
        try:
            cls = spec.registry.get(tname)
        except UnknownType as exc:
            raise self.error(f"{path}.type", str(exc)) from None
        params = {p.name: p for p in spec.params_of(cls)}
        unknown = [k for k in data if k != "type" and k not in params]
        if unknown and "type" not in data:
            err = self.missing_type(spec, path, tname, unknown)
            if err is not None:
                raise err
        for k in unknown:
            if not params:
                self.record(self.error(f"{path}.{k}", f"{spec.registry.kind} type {tname!r} takes no parameters"))
            else:
                self.record(self.unknown_key(path, k, params))
        out = {"type": tname}
        for name, p in params.items():
            out[name] = (self.attempt(self.value, p, data[name], f"{path}.{name}") if name in data
                         else self.attempt(self.default, p, f"{path}.{name}"))
        return out

    def default(self, p: Param, path):
        if p.required and p.default is None:
            raise self.error(path, "a value is required")
        return copy.deepcopy(p.default)


def resolve(data: dict, lines: dict, filename: str, base_dir: str) -> dict:
    """The resolved config; raises ConfigErrors naming every error found (one pass)."""
    r = Resolver(lines, filename, base_dir)
    cfg = r.section(SCHEMA, data, "")
    _check_domain(r, cfg, data)
    dim = _check_model(r, cfg, data)
    if not r.failed("output.writer") and cfg["output"]["writer"] is not None:
        from cellmig.registries import WRITERS
        try:
            WRITERS.get(cfg["output"]["writer"])
        except UnknownType as exc:
            r.record(r.error("output.writer", str(exc)))
    _check_petsc_options(r, cfg)
    t = cfg["time"]
    if not r.failed("time.dt", "time.end") and t["dt"] > t["end"]:
        r.record(r.error("time.dt", f"the step ({t['dt']:g} s) is longer than the run ({t['end']:g} s)"))
    if not r.errors:
        _build_parts(r, cfg)
    if not r.errors:
        _check_memory(r, cfg, dim)
    if not r.errors:
        r.attempt(check_formulas_on_domain, r, cfg["model"], cfg["domain"])
    if r.errors:
        raise ConfigErrors(r.errors)
    return cfg


def _check_domain(r: Resolver, cfg: dict, data: dict):
    """The domain type's own checks across its parameters, and the regions the config names
    against the ones the type declares."""
    dom = cfg["domain"]
    if dom is None:
        return
    cls = DOMAINS.get(dom["type"])
    for key, message in cls.check(dom):
        if not r.failed(f"domain.{key}"):
            r.record(r.error(f"domain.{key}", message))
    known = cls.regions
    if known is None:
        return
    for key in ("leading_edges", "symmetry"):
        for i, region in enumerate(dom.get(key) or []):
            if region not in known:
                close = difflib.get_close_matches(region, sorted(known), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                r.record(r.error(f"domain.{key}.{i}", f"a {dom['type']} has no boundary region {region!r} "
                                 f"(it has {', '.join(sorted(known))}){hint}"))
            elif key == "symmetry" and region not in cls.sides:
                straight = ", ".join(cls.sides) or "none"
                r.record(r.error(f"domain.{key}.{i}", f"symmetry planes must be straight sides "
                                 f"(a {dom['type']}'s: {straight})"))


def _check_petsc_options(r: Resolver, cfg: dict):
    """A config's PETSc options may not run programs, import code, read other files or write
    outside the run folder (core/options.py); the command line's are not checked."""
    from cellmig.core.options import config_option_refusals
    from cellmig.config.run_files import reserved
    if r.failed("solver.petsc_options"):
        return
    given_by_set = "solver.petsc_options" in r.lines.get("__set__", ())
    for key, why in config_option_refusals(cfg["solver"]["petsc_options"] or {}, reserved=reserved):
        if given_by_set:
            r.record(ConfigError("--set", None, "solver.petsc_options", f"{key}: {why}"))
        else:
            r.record(r.error(f"solver.petsc_options.{key}", why))


def _check_model(r: Resolver, cfg: dict, data: dict):
    dom = cfg["domain"]
    if dom is None or r.failed("domain.dim"):
        return None
    domain = domain_of(dom)
    dim = domain.dim
    tp = domain.thickness
    m = cfg["model"]
    if tp and not r.failed(f"domain.{tp}", "model.height"):
        # one thickness: the slab's height is the monolayer's h0 (the solid's h0 scales its
        # contact measure); either key may give it, both must then agree
        given_dom = tp in (data.get("domain") or {})
        given_model = "height" in (data.get("model") or {})
        if given_dom and given_model and not math.isclose(dom[tp], m["height"], rel_tol=1e-12):
            r.record(r.error("model.height", f"{m['height']:g} um differs from domain.{tp} ({dom[tp]:g} um): "
                             f"a {dom['type']}'s {tp} is the monolayer's initial height h0; give one of them"))
        elif given_dom:
            m["height"] = dom[tp]
        else:
            dom[tp] = m["height"]
    if m["reduction"] is None and not r.failed("model.reduction"):
        raw = data.get("model") if isinstance(data.get("model"), dict) else {}
        m["reduction"] = r.attempt(r.typed, SCHEMA["model"]["reduction"], raw.get("reduction"),
                                   "model.reduction", DEFAULT_REDUCTION[dim])
    if m["reduction"] is not None:
        red_dim = REDUCTIONS.get(m["reduction"]["type"]).dim
        if red_dim and red_dim != dim:
            r.record(r.error("model.reduction.type", f"reduction {m['reduction']['type']!r} is {red_dim}D but the "
                             f"domain {dom['type']!r} is {dim}D (use {DEFAULT_REDUCTION[dim]!r})"))
    return dim


def _check_memory(r: Resolver, cfg: dict, dim: int):
    """Refuse a mesh this host cannot hold, naming the estimate (config/resources.py): the
    cells' key where the domain has one, else the domain."""
    from .resources import too_large
    msg = too_large(cfg, dim)
    if msg is not None:
        key = next((k for k in ("cells", "cell_size", "file") if k in cfg["domain"]), None)
        r.record(r.error(f"domain.{key}" if key else "domain", msg))


def _build_parts(r: Resolver, cfg: dict):
    """Construct every typed part as a run would: data files (a substrate's CSV or image)
    are read now, so that `validate` finds a bad header or value, not the run."""
    for key, spec in SCHEMA["model"].items():
        if not isinstance(spec, Typed) or not cfg["model"].get(key):
            continue
        params = dict(cfg["model"][key])
        cls = spec.registry.get(params.pop("type"))
        try:
            cls(**params)
        except Exception as exc:   # a plugin's constructor may raise anything: name the section
            files = [p.name for p in cls.params if p.kind == "path" and params.get(p.name)]
            where = f"model.{key}.{files[0]}" if files else f"model.{key}"
            msg = str(exc) if isinstance(exc, (ValueError, OSError)) else f"{type(exc).__name__}: {exc}"
            if isinstance(exc, FileNotFoundError):
                msg = f"cannot read {exc.filename or exc}: no such file"
            r.record(r.error(where, msg))


def domain_sample_points(dom: dict):
    """Points (n, d) in μm covering the reference domain (its sides included), or None where
    the extent is known only once meshed (a mesh file): the domain type's `sample_points`."""
    return domain_of(dom).sample_points()


def check_formulas_on_domain(r: Resolver, model: dict, dom: dict):
    """Every formula parameter of the model's typed sections (a function of the position
    x, y, z in μm) must be finite on the reference domain: evaluated on sample points here,
    so that `cellmig validate` finds a formula that overflows, divides by zero or leaves its
    domain (a gmsh domain is checked on its mesh when the run starts)."""
    from cellmig.core.expr import Expression, UnsafeExpression
    pts = domain_sample_points(dom)
    if pts is None:
        return
    for key, spec in SCHEMA["model"].items():
        sec = model.get(key)
        if not isinstance(spec, Typed) or not sec:
            continue
        for p in spec.registry.get(sec["type"]).params:
            if p.kind == "expr" and sec.get(p.name) is not None:
                try:
                    v = Expression(sec[p.name]).require_finite(pts, where="on the domain")
                except UnsafeExpression as exc:
                    raise r.error(f"model.{key}.{p.name}", str(exc)) from None
                msg = _outside_range(p, v, pts)
                if msg:
                    raise r.error(f"model.{key}.{p.name}", msg)


def _outside_range(p: Param, v, pts) -> str | None:
    """A formula's values on the sample points against the parameter's own range (a
    substrate's stiffness > 0, as a uniform E must be): the first point outside, or None."""
    import numpy as np
    v = np.asarray(v, float)
    low = np.zeros(v.shape, bool) if p.minimum is None else (v <= p.minimum if p.exclusive_minimum else v < p.minimum)
    high = np.zeros(v.shape, bool) if p.maximum is None else v > p.maximum
    bad = low | high
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    at = ", ".join(f"{n} = {pts[i, k]:.6g}" for k, n in enumerate("xyz") if k < pts.shape[1])
    rng = []
    if p.minimum is not None:
        rng.append(f"{'>' if p.exclusive_minimum else '>='} {p.minimum:g}")
    if p.maximum is not None:
        rng.append(f"<= {p.maximum:g}")
    return (f"the formula is {v[i]:.6g} at {at} um, outside its range ({' and '.join(rng)}; "
            f"{int(bad.sum())} of {len(v)} sample points of the reference domain)")


def with_units(cfg: dict) -> dict:
    """The resolved config written back with explicit units (for config.resolved.yaml)."""
    def sec(schema, data):
        out = {}
        for k, spec in schema.items():
            if k not in data:
                continue
            v = data.get(k)
            if isinstance(spec, dict):
                out[k] = sec(spec, v or {})
            elif isinstance(spec, Typed):
                if v is None:
                    continue
                cls = spec.registry.get(v["type"])
                out[k] = {"type": v["type"], **{p.name: with_unit(v[p.name], p.unit) if p.kind == "float"
                                                and v[p.name] is not None else v[p.name] for p in spec.params_of(cls)}}
            else:
                out[k] = with_unit(v, spec.unit) if spec.kind == "float" and v is not None else v
        return out
    return sec(SCHEMA, cfg)


def json_schema() -> dict:
    """JSON Schema (draft 2020-12) of the whole config, every registered type included."""
    def param(p: Param):
        d = {"description": p.doc + (f" [{p.unit}]" if p.unit else "")}
        if p.kind == "float":
            d["type"] = ["string", "number"] if p.unit else "number"
            if p.unit:
                d["x-unit"] = p.unit
        elif p.kind == "int":
            d["type"] = "integer"
        elif p.kind == "bool":
            d["type"] = "boolean"
        elif p.kind in ("str", "expr", "path"):
            d["type"] = "string"
        elif p.kind == "list":
            d["type"] = "array"
            d["items"] = {"type": "string"}
        elif p.kind == "cells":
            d["type"] = ["integer", "array"]
        elif p.kind == "dict":
            d["type"] = "object"
        if p.choices:
            d["enum"] = list(p.choices)
        if p.default is not None and not p.required:
            d["default"] = p.default
        if p.minimum is not None and p.kind in ("int",) or (p.minimum is not None and not p.unit and p.kind == "float"):
            d["exclusiveMinimum" if p.exclusive_minimum else "minimum"] = p.minimum
        return d

    def typed(spec: Typed):
        variants = []
        for name in spec.registry.names():
            cls = spec.registry.get(name)
            props = {"type": {"const": name}}
            props.update({p.name: param(p) for p in spec.params_of(cls)})
            req = ["type"] + [p.name for p in cls.params if p.required]
            variants.append({"type": "object", "title": name, "description": (cls.__doc__ or "").strip(),
                             "properties": props, "required": req, "additionalProperties": False})
        return {"description": spec.doc, "oneOf": variants}

    def sec(schema):
        props = {}
        for k, spec in schema.items():
            props[k] = sec(spec) if isinstance(spec, dict) else typed(spec) if isinstance(spec, Typed) else param(spec)
        return {"type": "object", "properties": props, "additionalProperties": False}

    out = sec(SCHEMA)
    out["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    out["title"] = "cellmig scene configuration"
    return out
