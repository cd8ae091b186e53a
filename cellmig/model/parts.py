"""From a resolved config (internal units) to meshes, fields, conditions and terms.

This is the one place where the cell model meets the generic core: it picks the registered
types named in the config, builds the fields the reduction needs (Π only for the solid),
the conditions of the scene (p = outward normal on leading edges, symmetry planes, the
basal plane of the slab) and the list of terms, leaving out every term the scene does
not need.
"""
from __future__ import annotations

from dataclasses import dataclass


from cellmig.domains import domain_of
from cellmig.config import load_builtins
from cellmig.registries import FLOW_RULES, MATERIALS, REDUCTIONS, SUBSTRATES, TRACTIONS

load_builtins()


def make(registry, spec: dict):
    spec = dict(spec)
    cls = registry.get(spec.pop("type"))
    return cls(**spec)


@dataclass
class ModelParts:
    reduction: object
    material: object
    traction: object
    flow: object
    substrate: object
    h0: float


def build_parts(model: dict) -> ModelParts:
    return ModelParts(
        reduction=make(REDUCTIONS, model["reduction"]),
        material=make(MATERIALS, model["material"]),
        traction=make(TRACTIONS, model["traction"]),
        flow=make(FLOW_RULES, model["flow_rule"]),
        substrate=make(SUBSTRATES, model["substrate"]),
        h0=float(model["height"]),
    )


def fields_for(parts: ModelParts, degree: int, pressure_degree: int | None = None):
    """The reduction's fields (u, p; Π for the solid)."""
    return parts.reduction.fields(degree, pressure_degree)


def regions_of(dom: dict, key: str) -> list:
    """The leading edges / symmetry planes of a domain: as given (an empty list means none),
    else the shape's default."""
    given = dom.get(key)
    default = getattr(domain_of(dom), key)
    return list(default if given is None else given)


def check_regions(mesh, dom: dict):
    """A boundary region the config names but the mesh lacks is an error naming both."""
    have = set(mesh.boundary_regions)
    for key in ("leading_edges", "symmetry"):
        for region in dom.get(key) or []:
            if region not in have:
                raise ValueError(f"domain.{key}: the mesh has no boundary region {region!r}; "
                                 f"it has {', '.join(sorted(have)) or 'none'}")


def symmetry_axis(domain, region: str) -> int:
    """The axis normal to a symmetry plane of the domain (a straight side it declares)."""
    k = domain.symmetry_axis(region)
    if k is None:
        raise ValueError(f"domain.symmetry: {region!r} is no straight side of a {domain.type_name} "
                         "(symmetry planes must be)")
    return k


def check_substrate_finite(mesh, substrate):
    """E_s must be finite at the mesh's vertices (a formula or data file that overflows or
    leaves its range there is a config error, found before the first step). Collective: every
    rank raises the same message."""
    import numpy as np
    X = mesh.vertex_coords
    E = np.asarray(substrate.value(X), dtype=float) if len(X) else np.zeros(0)
    bad = ~np.isfinite(E)
    msg = None
    if bad.any():
        i = int(np.argmax(bad))
        at = ", ".join(f"{c:.6g}" for c in X[i])
        msg = f"model.substrate: E_s is not finite on the mesh: {E[i]} at ({at}) um ({int(bad.sum())} vertices)"
    msgs = [m for m in mesh.comm.allgather(msg) if m]
    if msgs:
        raise ValueError(msgs[0])


def region_axis(dom: dict, region: str, symmetry: bool = False):
    """The outward normal of a boundary region as (axis, sign) where the domain declares it
    (its straight, axis-aligned `sides`); None: the normal is taken from the mesh. A
    symmetry plane must be such a side (symmetry_axis says so otherwise)."""
    domain = domain_of(dom)
    if symmetry:
        return symmetry_axis(domain, region), 1.0
    return domain.sides.get(region)


def conditions(mesh, dom: dict, parts: ModelParts):
    """Dirichlet conditions of the reduction (Reduction.conditions): p = outward normal on
    leading edges; u·n = p·n = 0 on symmetry planes; its own (the slab's base stays on the
    substrate, u_z = 0, and p has no out-of-plane part, p_z = 0 on top and base)."""
    check_regions(mesh, dom)
    return parts.reduction.conditions(mesh, regions_of(dom, "leading_edges"), regions_of(dom, "symmetry"),
                                      lambda region, symmetry=False: region_axis(dom, region, symmetry))


FREE_BOUNDARY = "free boundary"


def free_boundary(mesh, dom: dict, reduction) -> str | None:
    """Mark the boundary faces where p is free — neither a leading edge (p = n) nor a plane
    with p·n = 0 (symmetry planes; the slab's top and base, p_z = 0) — in a label of that
    name; None if there are none on any rank. Terms integrated by parts put their boundary
    integral there. On leading edges and symmetry planes ψ = 0 or ψ·n = 0 and it vanishes;
    on the slab's top and base it does not (F⁻ᵀN tilts), but p is a field of the substrate
    plane and those faces are no edges of the monolayer in it, so it is left out by design
    (with it a slab with durotaxis would drift far less than the membrane: docs/model.md)."""
    import numpy as np
    from petsc4py import PETSc
    dm = mesh.dm
    excluded = regions_of(dom, "leading_edges") + regions_of(dom, "symmetry") + reduction.constrained_regions()
    tmp = "boundary faces (all)"
    dm.markBoundaryFaces(tmp, 1)
    allf = (np.asarray(dm.getStratumIS(tmp, 1).getIndices(), dtype=np.int64)
            if dm.getStratumSize(tmp, 1) else np.empty(0, np.int64))
    dm.removeLabel(tmp)
    drop = [mesh.region_points(r) for r in excluded if r in mesh.boundary_regions]
    # (not np.setdiff1d: it imports numpy.ma, a cost at every start; the stratum is sorted and unique)
    keep = allf[~np.isin(allf, np.concatenate(drop) if drop else np.empty(0, np.int64))]
    if mesh.comm.allreduce(len(keep)) == 0:
        return None
    if dm.hasLabel(FREE_BOUNDARY):
        dm.removeLabel(FREE_BOUNDARY)
    dm.createLabel(FREE_BOUNDARY)
    if len(keep):
        dm.getLabel(FREE_BOUNDARY).setStratumIS(1, PETSc.IS().createGeneral(keep.astype(PETSc.IntType), comm=PETSc.COMM_SELF))
    return FREE_BOUNDARY


def terms_for(parts: ModelParts, mechanics: bool = True, free_region: str | None = None):
    """The scene's terms (Reduction.terms); `free_region` (see free_boundary) receives the
    boundary integrals of terms integrated by parts (their `boundary_term(region)`)."""
    return parts.reduction.terms(parts, mechanics, free_region)
