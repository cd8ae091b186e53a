"""The reduction chain (strip = membrane = thin slab) and the stability of the mixed solid."""
import os

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sps
from mpi4py import MPI

from cellmig.config import load_config
from cellmig.core import mesh as meshes
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.library import Rate
from cellmig.core.problem import Problem
from cellmig.materials.neohookean import NeoHookean
from cellmig.physics.reductions import Solid
from cellmig.physics.terms import Momentum
from cellmig.model.simulation import Simulation

CONFIGS = os.path.join(os.path.dirname(__file__), "..", "configs")
COMMON = ["time.dt=20 min", "discretisation.degree=2"]


def _run(name, sets):
    cfg, _ = load_config(os.path.join(CONFIGS, name), COMMON + sets)
    sim = Simulation(cfg, None)
    sim.run()
    return sim.summary(), sim.layout.nglobal


@pytest.mark.slow
def test_strip_membrane_and_thin_slab_agree():
    strip = _run("homogeneous.yaml", ["domain.cells=50"])
    memb = _run("membrane_strip.yaml", ["domain.cells=[50, 1]"])
    slab = _run("slab_strip.yaml", ["domain.cells=[50, 1, 1]"])
    ref = strip[0]
    for other in (memb[0], slab[0]):
        for k in ("x_min", "x_max"):
            assert abs(other[k] / ref[k] - 1) < 5e-3, (k, other[k], ref[k])
        assert abs((other["x_max"] - 250) / (ref["x_max"] - 250) - 1) < 5e-3   # the displacement itself


def _blocks(n, degree_u):
    """Stokes-type blocks of the solid at rest (A: u–u, B: Π–u) and the pressure mass matrix."""
    comm = MPI.COMM_SELF
    mesh = meshes.box(comm, n, n, n)
    faces = ["left", "right", "front", "back", "bottom", "top"]
    lay = FieldLayout(mesh, [Field("u", 3, degree_u), Field("Pi", 1, 1)], [DirichletBC("u", f, 0.0) for f in faces])
    prob = Problem(lay, [Momentum(Solid(), NeoHookean(1.0), 1.0), Rate("Pi")])
    X = prob.create_global()
    prob.assemble_jacobian(0.0, X, X.duplicate(), 1.0, prob.J)   # shift 1: the Rate term is Π's mass matrix
    ai, aj, av = prob.J.getValuesCSR()
    K = sps.csr_matrix((av, aj, ai)).toarray()
    gidx = {}
    for f in ("u", "Pi"):
        idx, _, _ = lay.field_slices_of_local(f)
        g = lay.lgmap.apply(idx.ravel().astype(np.int32))
        gidx[f] = np.unique(g[g >= 0])
    u, p = gidx["u"], gidx["Pi"]
    return K[np.ix_(u, u)], K[np.ix_(p, u)], K[np.ix_(p, p)]


def inf_sup(n, degree_u):
    A, B, M = _blocks(n, degree_u)
    S = B @ np.linalg.solve(A, B.T)
    ev = sla.eigh(S, M, eigvals_only=True)
    return np.sqrt(max(ev[1], 0.0)), int((ev < 1e-10 * ev.max()).sum())   # ev[0]: the constant mode


def test_taylor_hood_is_inf_sup_stable_and_p1p1_is_not():
    th = [inf_sup(n, 2) for n in (2, 3, 4)]
    eq = [inf_sup(n, 1) for n in (2, 3, 4)]
    beta_th = [b for b, _ in th]          # measured: 0.173, 0.210, 0.219
    assert min(beta_th) > 0.15 and all(b2 >= b1 for b1, b2 in zip(beta_th, beta_th[1:]))  # bounded below
    assert all(z == 1 for _, z in th)     # the only pressure the velocity cannot see: the constant
    beta_eq = [b for b, _ in eq]          # measured: 0 with 24, 40, 48 zero modes
    # equal order: spurious pressure modes (checkerboards) that the displacement cannot see
    assert all(b < 1e-8 for b in beta_eq)
    zeros = [z for _, z in eq]
    assert zeros[0] > 1 and zeros == sorted(zeros) and zeros[-1] > zeros[0]


@pytest.mark.slow
def test_slab_loaded_on_its_base_only():
    """The traction on the basal face alone (a face integral) against the same traction spread
    through the thickness: a thin slab shears little, so the edges nearly agree."""
    thick = _run("slab_strip.yaml", ["domain.cells=[50, 1, 1]", "time.end=2 h"])[0]
    basal = _run("slab_strip.yaml", ["domain.cells=[50, 1, 1]", "time.end=2 h", "model.reduction.loading=basal"])[0]
    for k in ("disp_left", "disp_right"):
        assert abs(basal[k] / thick[k] - 1) < 0.01, (k, basal[k], thick[k])
    assert basal["disp_right"] != thick["disp_right"]          # a different loading, not the same code path


RECTANGLE_GEO = """// an unstructured 500 x 50 um rectangle with named sides
L = 500; W = 50;
Point(1) = {-L/2, -W/2, 0}; Point(2) = {L/2, -W/2, 0}; Point(3) = {L/2, W/2, 0}; Point(4) = {-L/2, W/2, 0};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Physical Curve("bottom") = {1}; Physical Curve("right") = {2}; Physical Curve("top") = {3};
Physical Curve("left") = {4}; Physical Surface("monolayer") = {1};
"""


@pytest.mark.slow
def test_membrane_on_an_unstructured_mesh_is_the_strip(tmp_path):
    """The membrane leg of the chain on a mesh that is not the strip by construction: gmsh
    triangles, several cells across, no row of vertices lined up with the strip's nodes."""
    (tmp_path / "rect.geo").write_text(RECTANGLE_GEO)
    text = open(os.path.join(CONFIGS, "membrane_strip.yaml")).read().splitlines()
    dom = ("domain: {type: gmsh, file: rect.geo, dim: 2, cell_size: 12 um, "
           "leading_edges: [left, right], symmetry: [bottom, top]}")
    (tmp_path / "m.yaml").write_text("\n".join(dom if line.startswith("domain:") else line for line in text))
    cfg, _ = load_config(str(tmp_path / "m.yaml"), COMMON)
    sim = Simulation(cfg, None)
    X = sim.mesh.vertex_coords
    inside = np.abs(X[:, 1]) < 25.0 - 1e-6
    assert sim.mesh.global_num_cells() > 300 and len(np.unique(np.round(X[inside, 1], 6))) > 20   # unstructured
    assert len(np.unique(np.round(X[:, 1], 6))) > 4          # several cells across
    sim.run()
    memb = sim.summary()
    strip = _run("homogeneous.yaml", ["domain.cells=50"])[0]
    for k in ("x_min", "x_max"):
        assert abs(memb[k] / strip[k] - 1) < 5e-3, (k, memb[k], strip[k])
    # measured: displacement 153.5729 against the strip's 153.5750 um (1.4e-5 relative)
    assert abs((memb["x_max"] - 250) / (strip["x_max"] - 250) - 1) < 1e-3
    assert abs(memb["x_centroid"]) < 1e-3 * memb["x_max"]
