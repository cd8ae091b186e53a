"""Substrates from data, terms that are left out, and every registered type's tangents."""
import numpy as np
import pytest

from cellmig.model.checking import check_type
from cellmig.config import load_config
from cellmig.model.parts import build_parts, terms_for
from cellmig.physics.substrates import Image, Profile
from cellmig.physics.terms import Durotaxis, Propulsion
from cellmig.config import load_builtins
from cellmig.registries import ALL


def test_csv_profile_substrate(tmp_path):
    p = tmp_path / "gel.csv"
    p.write_text("x,E\n-300,2\n0,20\n300,38\n")
    s = Profile(file=str(p), axis=0)
    x = np.array([[-400.0], [-150.0], [0.0], [150.0], [400.0]])
    assert np.allclose(s.value(x), [2.0, 11.0, 20.0, 29.0, 38.0])
    assert np.allclose(s.gradient_at(x)[:, 0], [0.0, 0.06, 0.06, 0.06, 0.0])


def test_vtk_image_substrate(tmp_path):
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkIOXML import vtkXMLImageDataWriter
    img = vtkImageData()
    img.SetDimensions(61, 11, 1)
    img.SetOrigin(-300.0, -50.0, 0.0)
    img.SetSpacing(10.0, 10.0, 1.0)
    X, Y = np.meshgrid(np.linspace(-300, 300, 61), np.linspace(-50, 50, 11), indexing="xy")
    E = 20.0 + 0.0575 * X + 0.01 * Y
    arr = numpy_to_vtk(E.ravel(), deep=True)
    arr.SetName("E")
    img.GetPointData().AddArray(arr)
    w = vtkXMLImageDataWriter()
    w.SetFileName(str(tmp_path / "gel.vti"))
    w.SetInputData(img)
    w.Write()
    s = Image(file=str(tmp_path / "gel.vti"), array="E")
    pts = np.array([[0.0, 0.0], [123.0, -17.0], [-250.0, 33.0]])
    assert np.allclose(s.value(pts), 20.0 + 0.0575 * pts[:, 0] + 0.01 * pts[:, 1], atol=1e-9)
    assert np.allclose(s.gradient_at(pts), [[0.0575, 0.01]] * 3, atol=1e-6)


def _terms(sets):
    cfg, _ = load_config(None, sets)
    return terms_for(build_parts(cfg["model"]))


def test_terms_a_scene_does_not_need_are_left_out():
    homogeneous = _terms([])
    assert not any(isinstance(t, Durotaxis) for t in homogeneous)
    assert not [t for t in homogeneous if isinstance(t, Propulsion)][0].position_dependent
    grad_i = _terms(["model.substrate.type=linear", "model.flow_rule.gamma=0.01 um/(MPa*s)"])
    assert any(isinstance(t, Durotaxis) for t in grad_i)
    assert not [t for t in grad_i if isinstance(t, Propulsion)][0].position_dependent   # ξ = 0
    grad_ii = _terms(["model.substrate.type=linear", "model.traction.xi=8 Pa"])
    assert not any(isinstance(t, Durotaxis) for t in grad_ii)                          # γ = 0
    assert [t for t in grad_ii if isinstance(t, Propulsion)][0].position_dependent


def _all_types():
    load_builtins()
    return [name for kind in ("materials", "reductions", "tractions", "flow_rules", "substrates")
            for name in ALL[kind].names() if kind != "substrates" or name not in ("profile", "image")]


@pytest.mark.parametrize("name", _all_types())
def test_every_registered_type_passes_the_term_checker(name):
    ok, report = check_type(name)
    assert ok, report
