"""A wound-healing (gap-closure) scene: two sheets of cells either side of a gap.

The sheets span x in [-length/2, -gap/2] and [gap/2, length/2], y in [-width/2, width/2].
Boundary regions: `wound` (the two sides facing the gap: the leading edges by default),
`outer` (the far ends), `bottom` and `top` (the long sides: symmetry planes by default,
so the default scene is a cut through a wide wound). Written against cellmig's public
plugin interface only: `cellmig.domains.Domain`, `cellmig.core.registry.Param`,
`cellmig.core.gmsh_io.load`.
"""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.domains import Domain

POS = dict(minimum=0.0, exclusive_minimum=True)


class Wound(Domain):
    """Two sheets of cells either side of a gap (a wound-healing assay), meshed with gmsh."""
    params = (
        Param("length", "um", 1000.0, doc="extent along x of both sheets and the gap (centred at x = 0)", **POS),
        Param("gap", "um", 200.0, doc="width of the gap between the sheets", **POS),
        Param("width", "um", 50.0, doc="extent along y", **POS),
        Param("cell_size", "um", 10.0, doc="target element size", **POS),
    )
    dim = 2
    regions = ("wound", "outer", "bottom", "top")
    leading_edges = ("wound",)
    symmetry = ("bottom", "top")
    sides = {"bottom": (1, -1.0), "top": (1, 1.0)}

    @property
    def generator(self):
        import gmsh
        return f"gmsh {gmsh.__version__} (cellmig-shapes wound)"

    @classmethod
    def check(cls, values):
        if values.get("gap") is not None and values.get("length") is not None and values["gap"] >= values["length"]:
            return [("gap", f"the gap ({values['gap']:g} um) must be narrower than the length ({values['length']:g} um)")]
        return []

    def sheets(self):
        """The two sheets as (x0, x1) intervals."""
        return (-self.length / 2, -self.gap / 2), (self.gap / 2, self.length / 2)

    def build_mesh(self, comm):
        from cellmig.core import gmsh_io
        return gmsh_io.load(comm, self.geometry, 2, size=self.cell_size)

    def geometry(self, gmsh):
        gmsh.model.add("wound")
        W = self.width
        surfaces = [gmsh.model.occ.addRectangle(x0, -W / 2, 0.0, x1 - x0, W) for x0, x1 in self.sheets()]
        gmsh.model.occ.synchronize()
        groups = {name: [] for name in self.regions}
        tol = 1e-9 * max(self.length, W)
        for s in surfaces:
            for _, c in gmsh.model.getBoundary([(2, s)], oriented=False):
                x0, y0, _, x1, y1, _ = gmsh.model.getBoundingBox(1, c)
                if abs(y1 - y0) <= tol:            # a long side
                    groups["bottom" if y0 < 0 else "top"].append(c)
                elif abs(abs(x0) - self.gap / 2) <= tol:
                    groups["wound"].append(c)
                else:
                    groups["outer"].append(c)
        for name, curves in groups.items():
            gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves), name)
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, surfaces), "monolayer")

    def sample_points(self):
        W = self.width
        pts = [np.column_stack([g.ravel() for g in np.meshgrid(np.linspace(x0, x1, 21), np.linspace(-W / 2, W / 2, 11),
                                                               indexing="ij")]) for x0, x1 in self.sheets()]
        return np.vstack(pts)
