"""Shapes meshed by gmsh: a disc, a rounded rectangle, and any .geo/.msh file."""
from __future__ import annotations

import math

import numpy as np

from cellmig.core.registry import Param
from cellmig.registries import DOMAINS

from .base import Domain, length
from .structured import grid

CELL_SIZE = length("cell_size", 10.0, "target element size for gmsh meshes")


class Meshed(Domain):
    def area(self) -> float | None:
        """The shape's area in μm² (None: unknown before meshing)."""
        return None

    def node_count(self, degree):
        """From the area: gmsh's triangles have sides of at most cell_size, and equilateral
        ones of side h put 2/(√3 h²) vertices on a unit area; degree k has about k² times as many
        nodes (a lower bound: gmsh's triangles are never larger)."""
        a = self.area()
        if a is None:
            return None
        return degree ** 2 * 2.0 / math.sqrt(3.0) * a / self.cell_size ** 2
    @property
    def generator(self):
        try:
            import gmsh
            return f"gmsh {gmsh.__version__}"
        except ImportError:  # pragma: no cover - a .msh read without the gmsh module
            return "gmsh (version unknown: module not importable)"


@DOMAINS.register("disc")
class Disc(Meshed):
    """A disc centred at the origin; p = outward normal all round its edge."""
    params = (length("radius", 250.0, "disc radius"), CELL_SIZE)
    dim = 2
    regions = ("edge",)
    leading_edges = ("edge",)

    def build_mesh(self, comm):
        from cellmig.core import gmsh_io
        return gmsh_io.load(comm, gmsh_io.disc(self.radius), 2, size=self.cell_size)

    def area(self):
        return math.pi * self.radius ** 2

    def sample_points(self):
        R = self.radius
        r, a = np.meshgrid(np.linspace(0.0, R, 21), np.linspace(0.0, 2 * np.pi, 64, endpoint=False))
        return np.column_stack([(r * np.cos(a)).ravel(), (r * np.sin(a)).ravel()])


@DOMAINS.register("rounded_rectangle")
class RoundedRectangle(Meshed):
    """A rectangle with rounded corners, centred at the origin; its whole edge leads."""
    params = (length("length", 500.0, "initial extent along x (centred at x = 0)"),
              length("width", 50.0, "extent along y"),
              length("corner_radius", 50.0, "rounded-rectangle corner radius"), CELL_SIZE)
    dim = 2
    regions = ("edge",)
    leading_edges = ("edge",)

    def build_mesh(self, comm):
        from cellmig.core import gmsh_io
        return gmsh_io.load(comm, gmsh_io.rounded_rectangle(self.length, self.width, self.corner_radius), 2,
                            size=self.cell_size)

    def area(self):
        rc = min(self.corner_radius, self.length / 2, self.width / 2)
        return self.length * self.width - (4.0 - math.pi) * rc ** 2

    def sample_points(self):
        L, W = self.length, self.width
        pts = grid((L, W), 41)
        rc = min(self.corner_radius, L / 2, W / 2)   # leave out the corners beyond the arcs
        c = np.clip(np.abs(pts), 0.0, [L / 2 - rc, W / 2 - rc])
        return pts[np.linalg.norm(np.abs(pts) - c, axis=1) <= rc * (1 + 1e-12)]


# a mesh file's symmetry planes are named by the axis of their normal
FILE_SYMMETRY_AXES = {"left": 0, "right": 0, "bottom": 1, "top": 1, "front": 1, "back": 1}


@DOMAINS.register("gmsh")
class GmshFile(Meshed):
    """A gmsh .geo or .msh file; its physical groups of facets are the boundary regions
    (symmetry planes are named by their normal: left/right for x, bottom/top/front/back for y).
    A .geo is read only if it is plain geometry: one that runs a program or reads or writes
    another file (SystemCall, Include, Merge, Save, Print, Printf to a file, OnelabRun, ...) is
    refused with its line; a mesh from someone else can always be given as a .msh."""
    params = (CELL_SIZE, Param("file", None, None, kind="path",
                    doc="a gmsh .geo or .msh file; a .geo only if it is plain geometry (one that runs a program or "
                        "reads or writes another file, e.g. SystemCall, Include, Merge, Save, Printf to a file, is "
                        "refused with its line): a mesh from someone else can be given as a .msh"),
              Param("dim", None, 2, kind="int", choices=(1, 2, 3), doc="dimension of a gmsh mesh"))

    def __init__(self, **values):
        super().__init__(**values)
        self.dim = int(self.dim)

    @classmethod
    def check(cls, values):
        if not values.get("file"):
            return [("file", "a gmsh domain needs a .geo or .msh file")]
        # a .geo is a program: one that runs commands or reads or writes other files is
        # refused here (validate) as at the run (cellmig/core/gmsh_io.py)
        from cellmig.core.gmsh_io import source_refusals
        return [("file", why) for why in source_refusals(values["file"])]

    def symmetry_axis(self, region):
        return FILE_SYMMETRY_AXES.get(region)

    def build_mesh(self, comm):
        from cellmig.core import gmsh_io
        return gmsh_io.load(comm, self.file, self.dim, size=self.cell_size)

    def node_count(self, degree):
        """A .msh file's node count (its $Nodes header, ASCII formats 2 and 4) times degree^dim;
        None for a .geo (meshed only when the run starts) or a header not read."""
        n = msh_node_count(self.file) if self.file and str(self.file).endswith(".msh") else None
        return None if n is None else float(n) * degree ** self.dim


def msh_node_count(path: str) -> int | None:
    """The number of nodes a gmsh .msh file declares (None where its header is not ASCII
    gmsh 2/4). Reads line by line up to the $Nodes header, never the whole file."""
    try:
        with open(path, "rb") as fh:
            version = None
            for _ in range(1_000_000):
                line = fh.readline(4096)
                if not line:
                    return None
                tag = line.strip()
                if tag == b"$MeshFormat":
                    head = fh.readline(4096).split()
                    version = head[0].decode() if head else None
                    if len(head) > 1 and head[1] != b"0":       # binary: the counts are not text
                        return None
                elif tag == b"$Nodes":
                    head = fh.readline(4096).split()
                    if version and version.startswith("4"):
                        return int(head[1])
                    return int(head[0])
    except (OSError, ValueError, IndexError, UnicodeDecodeError):
        return None
    return None
