"""Substrate stiffness fields E_s(x) (kPa, x in μm), evaluated at the cells' current position.

Each returns values (...,) and gradients (..., d) for points x (..., d). The gradient
enters the Jacobian (∂f̃/∂x, ∂E_s/∂x in the durotactic term); where a field is only
piecewise smooth (clipped ends, data) its gradient is the one-sided/piecewise one.
"""
from __future__ import annotations

import csv
import os

import numpy as np

from cellmig.core.expr import Expression
from cellmig.core.registry import Param
from cellmig.registries import SUBSTRATES

# the stiffest substrate a scene may have (kPa), as the material's modulus (materials/neohookean.py)
MAX_MODULUS = 1e6


class Substrate:
    params = ()
    is_uniform = False

    def __init__(self, **kw):
        for p in self.params:
            setattr(self, p.name, kw.get(p.name, p.default))

    def value(self, x):  # pragma: no cover
        raise NotImplementedError

    def data_extent(self) -> dict:
        """{axis: (lo, hi)} in μm where the field comes from data (beyond it E_s is held
        constant); empty for a field defined everywhere."""
        return {}

    def gradient_at(self, x):
        """Central differences of `value` (subclasses with a closed form override)."""
        h = 1e-3
        g = np.zeros(x.shape)
        for k in range(x.shape[-1]):
            e = np.zeros(x.shape[-1])
            e[k] = h
            g[..., k] = (self.value(x + e) - self.value(x - e)) / (2 * h)
        return g


@SUBSTRATES.register("uniform")
class Uniform(Substrate):
    """Homogeneous substrate of Young's modulus E."""
    params = (Param("E", "kPa", 20.0, minimum=0.0, exclusive_minimum=True, maximum=MAX_MODULUS, doc="Young's modulus"),)
    is_uniform = True

    def value(self, x):
        return np.full(x.shape[:-1], float(self.E))

    def gradient_at(self, x):
        return np.zeros(x.shape)


@SUBSTRATES.register("linear")
class Linear(Substrate):
    """E = E0 + g (x_axis − x0): an unbounded linear gradient (E may leave the physical range)."""
    params = (
        Param("E0", "kPa", 20.0, minimum=0.0, exclusive_minimum=True, maximum=MAX_MODULUS,
              doc="E at x0 (the monolayer centre)"),
        Param("gradient", "kPa/um", 0.0575, doc="dE/dx along `axis` (57.5 kPa/mm = 0.0575 kPa/μm)"),
        Param("x0", "um", 0.0, doc="where E = E0"),
        Param("axis", None, 0, kind="int", minimum=0, maximum=2, doc="direction of the gradient"),
    )

    def _lin(self, x):
        return float(self.E0) + float(self.gradient) * (x[..., int(self.axis)] - float(self.x0))

    def value(self, x):
        return self._lin(x)

    def gradient_at(self, x):
        g = np.zeros(x.shape)
        g[..., int(self.axis)] = float(self.gradient)
        return g


@SUBSTRATES.register("clipped_linear")
class ClippedLinear(Linear):
    """A gel's gradient with ends: the linear profile clipped to [E_min, E_max] (plateaus)."""
    params = Linear.params + (
        Param("E_min", "kPa", 2.0, minimum=0.0, exclusive_minimum=True, maximum=MAX_MODULUS, doc="soft-end plateau"),
        Param("E_max", "kPa", 50.0, minimum=0.0, exclusive_minimum=True, maximum=MAX_MODULUS,
              doc="stiff-end plateau"),
    )

    def value(self, x):
        return np.clip(self._lin(x), float(self.E_min), float(self.E_max))

    def gradient_at(self, x):
        lin = self._lin(x)
        g = np.zeros(x.shape)
        inside = (lin > float(self.E_min)) & (lin < float(self.E_max))
        g[..., int(self.axis)] = np.where(inside, float(self.gradient), 0.0)
        return g


@SUBSTRATES.register("profile")
class Profile(Substrate):
    """E(x) from a CSV profile: columns `x` (μm) and `E` (kPa), linearly interpolated,
    constant beyond the ends."""
    params = (
        Param("file", None, None, kind="path", required=True, doc="CSV with a header x,E (μm, kPa)"),
        Param("axis", None, 0, kind="int", minimum=0, maximum=2, doc="direction of the profile"),
    )

    def __init__(self, **kw):
        super().__init__(**kw)
        with open(self.file, newline="") as fh:
            reader = csv.DictReader(fh)
            rows = [(reader.line_num, r) for r in reader]
        if not reader.fieldnames or "x" not in reader.fieldnames or "E" not in reader.fieldnames:
            raise ValueError(f"{self.file}: expected a CSV with columns x (um) and E (kPa), "
                             f"got the header {','.join(reader.fieldnames or [])!r}")
        xy = np.empty((len(rows), 2))
        for i, (line, r) in enumerate(rows):      # every bad value named by its file and line
            for j, col in enumerate(("x", "E")):
                try:
                    xy[i, j] = float(r[col])
                except (TypeError, ValueError):
                    raise ValueError(f"{self.file}:{line}: column {col}: expected a number, got {r[col]!r}") from None
                if not np.isfinite(xy[i, j]):
                    raise ValueError(f"{self.file}:{line}: column {col}: expected a finite number, got {r[col]!r}")
            if xy[i, 1] <= 0:
                raise ValueError(f"{self.file}:{line}: column E: E must be > 0 kPa, got {r['E']}")
        order = np.argsort(xy[:, 0])
        self.xs, self.Es = xy[order, 0], xy[order, 1]
        if len(self.xs) < 2:
            raise ValueError(f"{self.file}: need at least two rows")
        if (np.diff(self.xs) <= 0).any():
            raise ValueError(f"{self.file}: two rows have the same x")
        self.slopes = np.diff(self.Es) / np.diff(self.xs)

    def data_extent(self):
        return {int(self.axis): (float(self.xs[0]), float(self.xs[-1]))}

    def value(self, x):
        return np.interp(x[..., int(self.axis)], self.xs, self.Es)

    def gradient_at(self, x):
        xa = x[..., int(self.axis)]
        k = np.clip(np.searchsorted(self.xs, xa) - 1, 0, len(self.slopes) - 1)
        inside = (xa > self.xs[0]) & (xa < self.xs[-1])
        g = np.zeros(x.shape)
        g[..., int(self.axis)] = np.where(inside, self.slopes[k], 0.0)
        return g


@SUBSTRATES.register("image")
class Image(Substrate):
    """E from a VTK image (.vti): point array `array` in kPa on a regular grid in μm,
    interpolated (bi/tri)linearly; constant beyond the grid."""
    params = (
        Param("file", None, None, kind="path", required=True, doc="a .vti image"),
        Param("array", None, "E", kind="str", doc="name of the point-data array (kPa)"),
    )

    def __init__(self, **kw):
        super().__init__(**kw)
        from scipy.interpolate import RegularGridInterpolator
        from vtkmodules.util.numpy_support import vtk_to_numpy
        from vtkmodules.vtkIOXML import vtkXMLImageDataReader
        if not os.path.exists(self.file):
            raise FileNotFoundError(self.file)
        if not _is_vtk_image(self.file):
            raise ValueError(f"{self.file}: not a readable VTK image file (.vti: XML VTKFile of type ImageData)")
        r = vtkXMLImageDataReader()
        r.SetFileName(self.file)
        r.Update()
        img = r.GetOutput()
        if img is None or r.GetErrorCode() or img.GetNumberOfPoints() == 0:
            raise ValueError(f"{self.file}: not a readable VTK image file (VTK's reader found no image in it)")
        arr = img.GetPointData().GetArray(self.array)
        if arr is None:
            names = [img.GetPointData().GetArrayName(i) for i in range(img.GetPointData().GetNumberOfArrays())]
            raise ValueError(f"{self.file}: no point array {self.array!r} (it has: {', '.join(names) or 'none'})")
        dims = img.GetDimensions()
        origin, spacing = img.GetOrigin(), img.GetSpacing()
        data = vtk_to_numpy(arr).reshape(dims[::-1]).T        # (nx, ny, nz)
        axes = [origin[k] + spacing[k] * np.arange(dims[k]) for k in range(3)]
        keep = [k for k in range(3) if dims[k] > 1]
        self.keep = keep
        self.lo = np.array([axes[k][0] for k in keep])
        self.hi = np.array([axes[k][-1] for k in keep])
        self.extent = {k: (float(axes[k][0]), float(axes[k][-1])) for k in keep}
        self.interp = RegularGridInterpolator([axes[k] for k in keep], data.squeeze(), bounds_error=False, fill_value=None)

    def data_extent(self):
        return dict(self.extent)

    def value(self, x):
        pts = np.zeros(x.shape[:-1] + (len(self.keep),))
        for j, k in enumerate(self.keep):
            pts[..., j] = x[..., k] if k < x.shape[-1] else 0.0
        pts = np.clip(pts, self.lo, self.hi)
        return self.interp(pts.reshape(-1, len(self.keep))).reshape(x.shape[:-1])


def _is_vtk_image(path: str) -> bool:
    """Whether the file starts as a VTK XML image does (`<?xml` or `<VTKFile`, with
    type="ImageData" in its first kilobytes): a PNG or random bytes are not, and VTK's reader
    would only print errors and give an empty image."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    return (text.startswith(b"<?xml") or text.startswith(b"<VTKFile")) and b"ImageData" in head


@SUBSTRATES.register("formula")
class Formula(Substrate):
    """E(x, y, z) in kPa from a formula in μm, through the safe evaluator (no eval)."""
    params = (Param("expression", None, None, kind="expr", required=True, example="clip(20 + 0.0575*x, 2, 50)",
                    minimum=0.0, exclusive_minimum=True, maximum=MAX_MODULUS,
                    doc="E in kPa, e.g. '20 + 0.0575*x' or 'clip(20 + 0.0575*x, 2, 50)'; > 0 (and <= 1e6) on the "
                        "reference domain, checked at validate on sample points"),)

    def __init__(self, **kw):
        super().__init__(**kw)
        self.expr = Expression(self.expression, ("x", "y", "z"))

    def value(self, x):
        env = {n: (x[..., k] if k < x.shape[-1] else np.zeros(x.shape[:-1])) for k, n in enumerate("xyz")}
        return np.broadcast_to(np.asarray(self.expr(**env), float), x.shape[:-1])
