"""The structured shapes: an interval, a rectangle and a box, centred at x = 0 along x
(and y), the box from z = 0 up; meshed by cellmig itself (cellmig.core.mesh)."""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.registries import DOMAINS

from .base import Domain, cells_per_axis, length

CELLS = Param("cells", None, 250, kind="cells", doc="cells along each axis (int, or a list per axis)")
LENGTH = length("length", 500.0, "initial extent along x (centred at x = 0)")
WIDTH = length("width", 50.0, "extent along y")


class Structured(Domain):
    @classmethod
    def check(cls, values):
        return cells_per_axis(values, cls.dim, cls.type_name)

    def node_count(self, degree):
        """Exactly prod(degree·n + 1): the simplices of every cell (an interval's, a square's
        two triangles, a cube's six Kuhn tetrahedra) put their P2 nodes on the grid of half cells."""
        cells = self.cells if isinstance(self.cells, list) else [self.cells] * self.dim
        return float(np.prod([degree * int(n) + 1.0 for n in cells]))


@DOMAINS.register("interval")
class Interval(Structured):
    """A 1D strip across its width: [-length/2, length/2] in equal cells."""
    params = (LENGTH, CELLS)
    dim = 1
    regions = ("left", "right")
    leading_edges = ("left", "right")
    sides = {"left": (0, -1.0), "right": (0, 1.0)}

    def build_mesh(self, comm):
        from cellmig.core import mesh as meshes
        L = self.length
        return meshes.interval(comm, int(self.cells), -L / 2, L / 2)

    def sample_points(self):
        L = self.length
        return np.linspace(-L / 2, L / 2, 201)[:, None]


@DOMAINS.register("rectangle")
class Rectangle(Structured):
    """A rectangle length × width of crossed triangles (symmetry on its long sides by default)."""
    params = (LENGTH, WIDTH, CELLS)
    dim = 2
    regions = ("left", "right", "bottom", "top")
    leading_edges = ("left", "right")
    symmetry = ("bottom", "top")
    sides = {"left": (0, -1.0), "right": (0, 1.0), "bottom": (1, -1.0), "top": (1, 1.0)}

    def build_mesh(self, comm):
        from cellmig.core import mesh as meshes
        L, W = self.length, self.width
        nx, ny = self.cells
        return meshes.rectangle(comm, int(nx), int(ny), (-L / 2, -W / 2), (L / 2, W / 2))

    def sample_points(self):
        return grid((self.length, self.width), 41)


@DOMAINS.register("box")
class Box(Structured):
    """A 3D slab length × width × height of tetrahedra, its base (`bottom`) on the substrate."""
    params = (LENGTH, WIDTH, length("height", 6.0, "thickness of a 3D slab (z from 0)"), CELLS)
    dim = 3
    regions = ("left", "right", "front", "back", "bottom", "top")
    leading_edges = ("left", "right")
    symmetry = ("front", "back")
    sides = {"left": (0, -1.0), "right": (0, 1.0), "front": (1, -1.0), "back": (1, 1.0),
             "bottom": (2, -1.0), "top": (2, 1.0)}
    thickness = "height"

    def build_mesh(self, comm):
        from cellmig.core import mesh as meshes
        L, W, H = self.length, self.width, self.height
        nx, ny, nz = self.cells
        return meshes.box(comm, int(nx), int(ny), int(nz), (-L / 2, -W / 2, 0.0), (L / 2, W / 2, H))

    def sample_points(self):
        return grid((self.length, self.width), 21, np.linspace(0.0, self.height, 11))


def grid(extent, n, z=None) -> np.ndarray:
    """n points per in-plane axis over a centred extent (and the given z levels)."""
    axes = [np.linspace(-e / 2, e / 2, n) for e in extent] + ([z] if z is not None else [])
    return np.column_stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")])
