"""Outputs that show the mechanics, from the same material state as the equations.

history.csv (σ_xx max), profile.csv (σ_xx) and the VTK series (σ, traction, E_s, J, height)
report the committed state: for a viscoelastic law, its relaxed branch.
"""
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
from mpi4py import MPI

from conftest import ROOT, run_cellmig


def test_reported_stress_of_a_held_maxwell_stretch_follows_its_closed_form():
    """A strip held at a homogeneous stretch λ from t = 0: the Maxwell metric obeys
    A_n = C + (I − C)(1 + Δt/τ)^−n (backward Euler, exact), so the reported Cauchy stress is
    σ_xx = μ(λ² − λ⁻²) + μ_v(λ²/A_xx − λ⁻²/A_zz), relaxing to the spring's μ(λ² − λ⁻²)."""
    import cellmig_lab.maxwell as cellmig_lab          # installed by the set-up with cellmig
    from cellmig.model import diagnostics
    from cellmig.core import mesh as meshes
    from cellmig.core.fields import DirichletBC, Field, FieldLayout
    from cellmig.core.problem import Problem
    from cellmig.core.timestepping import TimeIntegrator, TimeSettings
    from cellmig.physics.flow_rules import DiffusionDurotaxis
    from cellmig.physics.reductions import Strip
    from cellmig.physics.substrates import Uniform
    from cellmig.physics.terms import Momentum

    lam, L, mu, mu_v, tau, dt, h0 = 1.3, 100.0, 2.5, 4.0, 600.0, 60.0, 6.0
    law = cellmig_lab.MaxwellNeoHookean(mu, mu_v, tau)
    mesh = meshes.interval(MPI.COMM_WORLD, 10, 0.0, L)
    lay = FieldLayout(mesh, [Field("u", 1, 1), Field("p", 1, 1)],
                      [DirichletBC("u", "left", 0.0), DirichletBC("u", "right", (lam - 1.0) * L),
                       DirichletBC("p", "left", -1.0), DirichletBC("p", "right", 1.0)])
    red = Strip()
    # p diffuses beside (no propulsion): the mechanics is the held stretch alone
    prob = Problem(lay, [Momentum(red, law, h0)] + DiffusionDurotaxis(kappa=0.3).terms(Uniform(E=20.0)))
    from cellmig.physics.traction_laws import LinearStiffness
    sim = SimpleNamespace(problem=prob, mesh=mesh, layout=lay,
                          parts=SimpleNamespace(reduction=red, material=law, h0=h0, traction=LinearStiffness(),
                                                substrate=Uniform(E=20.0)))
    X = prob.create_global()
    reported, prof = [], []

    def monitor(step, t, dt_taken, Xv, its):
        if step:
            U = prob.local_solution(Xv, t)
            reported.append(diagnostics.summary(sim, U)["sigma_xx_max"])
            rows = diagnostics.profile(sim, U)
            prof.append(None if rows is None else rows[:, 2])
    TimeIntegrator(prob, TimeSettings(t_end=20 * dt, dt=dt)).run(X, monitor)
    n = np.arange(1, 21)
    r = (1.0 + dt / tau) ** (-n)
    C, Cz = lam ** 2, lam ** -2
    Axx, Azz = C + (1 - C) * r, Cz + (1 - Cz) * r
    exact = mu * (lam ** 2 - lam ** -2) + mu_v * (lam ** 2 / Axx - lam ** -2 / Azz)
    assert np.abs(np.array(reported) - exact).max() <= 1e-6 * exact.max()
    assert exact[-1] < 0.6 * exact[0]                          # it did relax (not the unrelaxed branch)
    if MPI.COMM_WORLD.Get_rank() == 0:
        for k, p in enumerate(prof):                           # homogeneous: every profile point alike
            assert np.abs(p - exact[k]).max() <= 1e-6 * exact.max()


def _run(tmp_path, name, ranks, *sets):
    d = tmp_path / name
    more = sum((["--set", s] for s in sets), [])
    r = run_cellmig("run", os.path.join(ROOT, "configs", "membrane_strip.yaml"), "-o", d, "-q", "--set", "time.end=30 min",
                    "--set", "output.figures=false", "--set", "domain.cells=[50, 3]", *more, ranks=ranks, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    return d


def _last_dataset(d, which=-1):
    import xml.etree.ElementTree as ET
    from vtkmodules.vtkIOXML import vtkXMLPUnstructuredGridReader, vtkXMLUnstructuredGridReader
    f = [e.get("file") for e in ET.parse(d / "fields.pvd").getroot().iter("DataSet")][which]
    rd = vtkXMLPUnstructuredGridReader() if f.endswith(".pvtu") else vtkXMLUnstructuredGridReader()
    rd.SetFileName(str(d / f))
    rd.Update()
    return rd.GetOutput()


def _arrays(grid):
    from vtkmodules.util import numpy_support as ns
    pts = ns.vtk_to_numpy(grid.GetPoints().GetData())
    conn = ns.vtk_to_numpy(grid.GetCells().GetConnectivityArray()).reshape(grid.GetNumberOfCells(), -1)
    pd = {grid.GetPointData().GetArrayName(i): ns.vtk_to_numpy(grid.GetPointData().GetArray(i))
          for i in range(grid.GetPointData().GetNumberOfArrays())}
    cd = {grid.GetCellData().GetArrayName(i): ns.vtk_to_numpy(grid.GetCellData().GetArray(i))
          for i in range(grid.GetCellData().GetNumberOfArrays())}
    return pts, conn, pd, cd


def test_vtk_series_carries_the_mechanics_and_matches_profile_csv(tmp_path):
    d = _run(tmp_path, "m1", 1, "output.every=1")
    pts, conn, pd, cd = _arrays(_last_dataset(d))
    for name in ("u", "p", "traction [kPa]", "E_s [kPa]"):
        assert name in pd, sorted(pd)
    for name in ("sigma [kPa]", "sigma_xx [kPa]", "J [-]", "height [um]"):
        assert name in cd, sorted(cd)
    sig = cd["sigma [kPa]"].reshape(-1, 3, 3)
    assert np.array_equal(sig[:, 0, 0], cd["sigma_xx [kPa]"]) and np.abs(sig[:, 2, :]).max() == 0.0   # plane stress
    assert np.allclose(cd["height [um]"] * cd["J [-]"], 6.0, rtol=1e-12)                 # h J = h0
    # the traction is f̃ p − ζ u̇ with backward Euler's own rate: recomputed from the last two
    # outputs (written every step) and the resolved traction law
    from cellmig.config import load_config
    law = load_config(str(d / "config.resolved.yaml"))[0]["model"]["traction"]     # internal units
    f_ref, xi, E_ref, zeta = (law[k] for k in ("f_ref", "xi", "E_ref", "zeta"))
    prev = _arrays(_last_dataset(d, -2))[2]
    hist = np.genfromtxt(d / "history.csv", delimiter=",", names=True)
    v = (pd["u"] - prev["u"]) / hist["dt"][-1]
    E = pd["E_s [kPa]"]
    T_expected = (f_ref + xi * E / E_ref)[:, None] * pd["p"] - zeta * v
    T = pd["traction [kPa]"]
    assert np.abs(T - T_expected).max() <= 1e-9 * np.abs(T_expected).max()
    assert 0.1 < np.abs(T[:, 0]).max() < f_ref                # friction takes a real part of it
    assert np.allclose(E, 20.0)
    # profile.csv's σ_xx at its points equals the VTK cell value of the cell holding each point
    prof = np.genfromtxt(d / "profile.csv", delimiter=",", names=True)
    ymid = 0.5 * (pts[:, 1].min() + pts[:, 1].max())
    X = np.column_stack([prof["X"], np.full(len(prof), ymid)])   # the midline, reference coordinates
    tri = pts[conn][:, :, :2]
    J = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=-1)       # (nc, 2, 2)
    xi = np.einsum("cij,ncj->nci", np.linalg.inv(J), X[:, None, :] - tri[None, :, 0])
    bary = np.concatenate([1 - xi.sum(-1, keepdims=True), xi], axis=-1)
    inside = (bary > 1e-9).all(-1)                                              # strictly inside
    rows = inside.any(axis=1)
    assert rows.sum() > 50
    cell = inside[rows].argmax(axis=1)
    assert np.allclose(prof["sigma_xx"][rows], cd["sigma_xx [kPa]"][cell], rtol=1e-12, atol=1e-12)
    # and history.csv's σ_xx max is the VTK's largest cell value at the last step
    hist = np.genfromtxt(d / "history.csv", delimiter=",", names=True)
    assert np.isclose(hist["sigma_xx_max"][-1], cd["sigma_xx [kPa]"].max(), rtol=1e-12)


def test_one_and_two_ranks_write_the_same_arrays(tmp_path):
    a = _arrays(_last_dataset(_run(tmp_path, "r1", 1)))
    b = _arrays(_last_dataset(_run(tmp_path, "r2", 2)))
    assert sorted(a[2]) == sorted(b[2]) and sorted(a[3]) == sorted(b[3])
    # match cells by their centroids (a 2-rank series writes shared vertices twice)
    from scipy.spatial import cKDTree
    ca, cb = a[0][a[1]].mean(axis=1), b[0][b[1]].mean(axis=1)
    dist, j = cKDTree(cb).query(ca)
    assert dist.max() < 1e-9
    for name in a[3]:
        if name == "rank":
            continue
        va, vb = a[3][name], b[3][name][j]
        assert np.abs(va - vb).max() <= 1e-8 * max(np.abs(va).max(), 1.0), name
    dist, k = cKDTree(b[0]).query(a[0])
    assert dist.max() < 1e-9
    for name in a[2]:
        va, vb = a[2][name], b[2][name][k]
        assert np.abs(va - vb).max() <= 1e-8 * max(np.abs(va).max(), 1.0), name


def test_vtu_writer_round_trips_through_vtk_and_meshio_in_several_zlib_blocks(tmp_path):
    """cellmig writes .vtu itself (no vtk import): the file must read back exactly with
    vtk's own reader and with meshio, also for arrays longer than one 32 KiB zlib block."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    from cellmig.core.output import _BLOCK, _write_vtu
    rng = np.random.default_rng(3)
    n = 5000                                  # 5000 × 3 × 8 B = 120 kB: four blocks
    assert n * 3 * 8 > 3 * _BLOCK
    xyz = rng.normal(size=(n, 3))
    conn = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    u = rng.normal(size=(n, 3))
    s = rng.normal(size=n - 1)
    path = str(tmp_path / "a.vtu")
    _write_vtu(path, xyz, conn, 3, [("u", u), ("E_s [kPa]", u[:, 0].copy())], [("sigma_xx [kPa]", s)])
    r = vtkXMLUnstructuredGridReader()
    r.SetFileName(path)
    r.Update()
    g = r.GetOutput()
    assert (g.GetNumberOfPoints(), g.GetNumberOfCells(), g.GetCellType(0)) == (n, n - 1, 3)
    assert np.array_equal(vtk_to_numpy(g.GetPoints().GetData()), xyz)
    assert np.array_equal(vtk_to_numpy(g.GetPointData().GetArray("u")), u)
    assert np.array_equal(vtk_to_numpy(g.GetPointData().GetArray("E_s [kPa]")), u[:, 0])
    assert np.array_equal(vtk_to_numpy(g.GetCellData().GetArray("sigma_xx [kPa]")), s)
    assert np.array_equal(vtk_to_numpy(g.GetCells().GetConnectivityArray()), conn.ravel())
    import meshio
    m = meshio.read(path)
    assert np.array_equal(m.points, xyz) and np.array_equal(m.cells[0].data, conn)
    assert np.array_equal(m.point_data["u"], u)


def test_probe_on_a_node_takes_the_cell_on_the_side_asked_for():
    """A node of a 1D mesh lies in two cells: the probe of side "left" takes the cell ending
    there, "right" the one starting there (at the mesh's ends, the only cell), also for a
    point a rounding below or above the node and in any order of the cells; profile.csv's
    σ_xx at a node is the mean of the two."""
    from cellmig.core.probe import _interval_candidates
    x = np.array([0.0, 1.0, 2.0, 3.0, 3.5, 4.0])     # cells 0..4
    Xv = np.stack([x[:-1], x[1:]], axis=1)[:, :, None]
    perm = np.array([3, 0, 4, 1, 2])                   # cells in any order
    P = np.array([[0.0], [1.0], [2.0 - 1e-13], [3.0 + 1e-13], [3.5], [4.0], [2.5]])
    left = perm[_interval_candidates(Xv[perm], P, 1e-9, "left")]
    right = perm[_interval_candidates(Xv[perm], P, 1e-9, "right")]
    assert left[:, 0].tolist() == [0, 0, 1, 2, 3, 4, 2]
    assert right[:, 0].tolist() == [0, 1, 2, 3, 4, 4, 2]
    assert left[:, 1].tolist() == right[:, 0].tolist() and right[:, 1].tolist() == left[:, 0].tolist()


def test_vtk_attribute_quoting_round_trips():
    import xml.etree.ElementTree as ET

    from cellmig.core.output import quoteattr
    for name in ["sigma_xx", 'a&b<c>"d\'', "x\ty\nz", "σ_xx [kPa]"]:
        assert ET.fromstring(f"<a n={quoteattr(name)}/>").get("n") == name
