"""What a domain type declares: the shape of the monolayer's reference configuration.

A domain is a registered type (registry `cellmig.registries.DOMAINS`, entry-point group
`cellmig.domains`), like a material: its parameters with units (`params`, a tuple of
`Param`), and, for the schema and the scene builder:

- `dim`: its dimension (None: given by a parameter; the instance then sets `self.dim`);
- `regions`: its named boundary regions (None: known only once meshed, e.g. a mesh file);
- `leading_edges`, `symmetry`: the regions that are leading edges (p = outward normal) and
  symmetry planes (u·n = p·n = 0) when the config names none;
- `sides`: for straight, axis-aligned sides, region → (axis, sign) of the outward normal
  (their conditions are then set per component, exactly; symmetry planes must be such sides);
- `thickness`: the name of the parameter that is the monolayer's initial height h0 (a slab), or None.

An instance is built from the resolved parameters (internal units) and builds its mesh
(`build_mesh(comm)`); `sample_points()` covers the reference domain for the schema's
formula checks before any mesh exists. Nothing outside a shape's own module branches on
its name.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param

POS = dict(minimum=0.0, exclusive_minimum=True)


def length(name: str, default: float, doc: str) -> Param:
    """A positive length parameter in μm (the common kind of a shape's parameter)."""
    return Param(name, "um", default, doc=doc, **POS)


class Domain:
    params: tuple = ()
    dim: int | None = None
    regions: tuple | None = None
    leading_edges: tuple = ()
    symmetry: tuple = ()
    sides: dict = {}
    thickness: str | None = None
    generator: str = "cellmig (structured)"     # for run.json's mesh section

    def __init__(self, **values):
        known = {p.name for p in self.params}
        unknown = set(values) - known
        if unknown:
            raise TypeError(f"domain type {self.type_name!r} takes no parameter {', '.join(sorted(unknown))}")
        for p in self.params:
            setattr(self, p.name, values.get(p.name, p.default))

    # -- the schema's checks -------------------------------------------------------------
    @classmethod
    def check(cls, values: dict) -> list[tuple[str, str]]:
        """Checks across parameters of resolved values, as (parameter, message) pairs; may
        normalise `values` in place (e.g. one number of cells for every axis)."""
        return []

    def symmetry_axis(self, region: str) -> int | None:
        """The axis normal to a symmetry plane (None: not a straight side of this shape)."""
        side = self.sides.get(region)
        return None if side is None else side[0]

    # -- building ------------------------------------------------------------------------
    def build_mesh(self, comm):
        raise NotImplementedError(f"domain type {type(self).__name__} builds no mesh")

    def sample_points(self) -> np.ndarray | None:
        """Points (n, dim) in μm covering the reference domain (its sides included), or None
        where the extent is known only once meshed."""
        return None

    def node_count(self, degree: int) -> float | None:
        """About how many Lagrange nodes of `degree` the mesh will have, without meshing (the
        schema's memory estimate), or None where that is known only once meshed."""
        return None

    @classmethod
    def describe_type(cls) -> dict:
        """What `cellmig plugins` shows besides the parameters."""
        return {"dim": cls.dim if cls.dim is not None else "from its parameters",
                "regions": list(cls.regions) if cls.regions is not None else "from the mesh",
                "leading_edges": list(cls.leading_edges), "symmetry": list(cls.symmetry)}


def cells_per_axis(values: dict, dim: int, type_name: str) -> list[tuple[str, str]]:
    """`cells` as one number per axis (an int is used for every axis; a 1D shape keeps an int)."""
    cells = values.get("cells")
    if cells is None:
        return []
    n = 1 if not isinstance(cells, list) else len(cells)
    if isinstance(cells, int):
        cells = [cells] * dim if dim > 1 else cells
    elif n != dim:
        return [("cells", f"expected {dim} numbers of cells for a {type_name}, got {n}")]
    if dim == 1 and isinstance(cells, list):
        cells = cells[0]
    values["cells"] = cells
    return []
