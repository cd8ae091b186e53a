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
import os
import subprocess
import sys
from functools import lru_cache
from importlib import metadata

from mpi4py import MPI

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


def origin_of(cls, source: str | None = None) -> dict:
    """{module, package, version} of a registered class (source: the distribution its entry
    point came from, if any); a module no installed distribution provides gets
    `source_sha256` of its file instead of a version."""
    module = cls.__module__
    top = module.split(".")[0]
    if top == "cellmig":
        return {"module": module, "package": "cellmig", "version": cellmig.__version__}
    dists = ([source] if source and source != "built-in" else []) + (_packages_of_modules().get(top) or [])
    for dist in dists:
        try:
            return {"module": module, "package": dist, "version": metadata.version(dist)}
        except (metadata.PackageNotFoundError, ValueError):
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
        e = reg.entry(spec["type"])
        out[sec] = {"type": spec["type"], **origin_of(e.cls, e.source)}
    dom = cfg.get("domain") or {}
    if dom.get("type"):                      # a plugin's shape names its package too
        from cellmig.registries import DOMAINS
        e = DOMAINS.entry(dom["type"])
        out["domain"] = {"type": dom["type"], **origin_of(e.cls, e.source)}
    writer = (cfg.get("output") or {}).get("writer")
    if writer:
        e = WRITERS.entry(writer)
        out["output.writer"] = {"type": writer, **origin_of(e.cls, e.source)}
    return out


def _version_of(origin: dict) -> str:
    if origin.get("package"):
        return f"{origin['package']} {origin['version']}"
    return f"{origin['module']} (file sha256 {str(origin.get('source_sha256'))[:12]})"


def fingerprint(cfg: dict, resolved_text: str) -> dict:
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


# -- what PETSc did --------------------------------------------------------------------
def solver_info(ts) -> dict:
    """The time stepper, nonlinear and linear solvers as PETSc set them up (read from the
    objects after set-up, so options from the config, the defaults and the command line
    are all accounted for)."""
    snes = ts.getSNES()
    ksp = snes.getKSP()
    out = {"ts_type": ts.getType(), "snes_type": snes.getType()}
    try:
        out["line_search"] = snes.getLineSearch().getType()
    except Exception:
        pass
    out.update(_ksp_info(ksp))
    return out


def _ksp_info(ksp, depth=0) -> dict:
    pc = ksp.getPC()
    out = {"ksp_type": ksp.getType(), "pc_type": pc.getType()}
    if ksp.getType() != "preonly":
        rtol, atol, _, max_it = ksp.getTolerances()
        out.update(ksp_rtol=rtol, ksp_atol=atol, ksp_max_it=max_it)
    if pc.getType() in ("lu", "cholesky", "ilu", "icc"):
        try:
            out["factor_solver_type"] = pc.getFactorSolverType()
        except Exception:
            pass
    if depth < 2:
        subs = []
        try:
            if pc.getType() == "bjacobi":
                subs = pc.getBJacobiSubKSP()[:1]
            elif pc.getType() == "asm":
                subs = pc.getASMSubKSP()[:1]
            elif pc.getType() == "fieldsplit":
                subs = pc.getFieldSplitSubKSP()
            elif pc.getType() == "python":          # cellmig's augmented-Lagrangian PC: its inner solves
                ctx = pc.getPythonContext()
                out["python_type"] = f"{type(ctx).__module__}.{type(ctx).__name__}"
                subs = ctx.sub_ksps() if hasattr(ctx, "sub_ksps") else []
        except Exception:
            subs = []
        if subs:
            out["sub"] = [_ksp_info(k, depth + 1) for k in subs]
    return out


# PETSc's own event log: every rank measures, run.json has the slowest rank's seconds
TIMED_EVENTS = {"assembly_seconds": ("SNESFunctionEval", "SNESJacobianEval"),
                "linear_solve_seconds": ("KSPSolve",), "factorisation_seconds": ("PCSetUp",)}


def start_event_log() -> None:
    from petsc4py import PETSc
    PETSc.Log.begin()


def event_seconds(comm=None) -> dict:
    """Seconds so far in PETSc's events (collective over `comm`, the run's, default
    MPI.COMM_WORLD: the maximum over its ranks)."""
    import numpy as np
    from mpi4py import MPI
    from petsc4py import PETSc
    vals = np.array([sum(PETSc.Log.Event(e).getPerfInfo()["time"] for e in evs) for evs in TIMED_EVENTS.values()])
    (comm or MPI.COMM_WORLD).Allreduce(MPI.IN_PLACE, vals, op=MPI.MAX)
    return dict(zip(TIMED_EVENTS, vals.tolist()))


# -- the mesh --------------------------------------------------------------------------
def mesh_info(sim) -> dict:
    """Cells, nodal dofs per field (Dirichlet-constrained included), unknowns of the system,
    shortest and longest cell edge (μm), and what made the mesh. Collective."""
    import numpy as np
    from mpi4py import MPI

    from cellmig.core.mesh import REF_EDGES
    mesh, lay, comm = sim.mesh, sim.layout, sim.comm
    U = np.zeros(lay.nlocal)
    dofs = {}
    for f in lay.fields:
        _, v = lay.owned_node_values(f.name, U)
        dofs[f.name] = int(comm.allreduce(int(v.size)))
    X = mesh.cell_vertex_coords()
    e = REF_EDGES[mesh.dim]
    h = np.linalg.norm(X[:, e[:, 1]] - X[:, e[:, 0]], axis=2) if len(X) else np.zeros((0, 1))
    hmin = comm.allreduce(float(h.min()) if h.size else np.inf, op=MPI.MIN)
    hmax = comm.allreduce(float(h.max()) if h.size else 0.0, op=MPI.MAX)
    gen = sim.domain.generator                 # what built the mesh: the domain type says
    return {"cells": mesh.global_num_cells(), "dofs": dofs, "unknowns": int(lay.nglobal),
            "h_min": hmin, "h_max": hmax, "generator": gen}


def resolved_defaults(sim, dt_min: float | None) -> dict:
    """The values behind the config's null defaults, as this run used them."""
    from cellmig.config.units import with_unit
    a = sim.problem.assembler
    out = {"discretisation.quadrature_degree": int(a.qdeg),
           "quadrature_degree_per_term": {type(t).__name__: int(rule.degree) for rule, ts in a.groups for t in ts}}
    if "Pi" in sim.layout.index:
        out["discretisation.pressure_degree"] = int(sim.layout.fields[sim.layout.index["Pi"]].degree)
    if dt_min is not None:
        out["time.dt_min"] = with_unit(float(dt_min), "s")
    return out


@lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The revision of the cellmig source this process imported (once per process: two git
    calls for every point of a sweep otherwise)."""
    here = os.path.dirname(os.path.abspath(cellmig.__file__))
    try:
        out = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            dirty = subprocess.run(["git", "-C", here, "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return None


def versions() -> dict:
    import mpi4py
    import numpy
    import petsc4py
    from petsc4py import PETSc
    return {"cellmig": cellmig.__version__, "git": git_revision(),
            "petsc": ".".join(map(str, PETSc.Sys.getVersion())), "petsc4py": petsc4py.__version__,
            "mpi4py": mpi4py.__version__, "numpy": numpy.__version__,
            "mpi": mpi_library(), "mpi_standard": "{}.{}".format(*MPI.Get_version()),
            "python": sys.version.split()[0]}


def mpi_library() -> str:
    """The MPI library's own version string, as mpi4py gives it less the C string's NUL
    terminator (OpenMPI's ends in one) and surrounding white space."""
    return MPI.Get_library_version().replace("\x00", "").strip()
