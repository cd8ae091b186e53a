"""1 rank against N ≥ 2 ranks (run under mpiexec -n 2, or 3), and the N-rank ParaView output."""
import os

import numpy as np
import pytest
from mpi4py import MPI

import mms
from cellmig.core.output import VTKSeries
from cellmig.core.timestepping import TimeIntegrator, TimeSettings

pytestmark = pytest.mark.mpi


def _gather_nodes(problem, U, field):
    xy, vals = problem.layout.owned_node_values(field, U)
    comm = problem.mesh.comm
    allxy = np.vstack(comm.allgather(xy))
    allv = np.vstack(comm.allgather(vals))
    return allxy, allv


def _sorted(xy, v):
    order = np.lexsort(np.round(xy, 9).T[::-1])
    return xy[order], v[order]


def _solve(comm, dim, n, degree, transient):
    prob, ex = mms.build(comm, dim, n, degree, transient=transient)
    if transient:
        X = mms.initial_vector(prob, 0.0, ex)
        ts = TimeIntegrator(prob, TimeSettings(t_end=0.2, dt=0.05, method="bdf", order=2,
                                               snes_rtol=1e-12, snes_atol=1e-13))
        ts.run(X)
        ts.destroy()
        t = 0.2
    else:
        X = prob.solve_steady(t=0.0)
        t = 0.0
    U = prob.local_solution(X, t)
    out = {f: _sorted(*_gather_nodes(prob, U, f)) for f in ("c", "v")}
    return prob, out


@pytest.mark.parametrize("dim,n,degree,transient", [(2, 12, 2, False), (3, 4, 2, False), (2, 10, 1, True)])
def test_one_and_two_ranks_agree(dim, n, degree, transient):
    world = MPI.COMM_WORLD
    assert world.Get_size() >= 2
    _, par = _solve(world, dim, n, degree, transient)
    _, ser = _solve(MPI.COMM_SELF, dim, n, degree, transient)
    for f in ("c", "v"):
        (xp, vp), (xs, vs) = par[f], ser[f]
        assert xp.shape == xs.shape, "both runs must hold every node once"
        assert np.abs(xp - xs).max() < 1e-12
        rel = np.abs(vp - vs).max() / np.abs(vs).max()
        assert rel <= 1e-8, (f, rel)


def test_two_rank_output_is_one_dataset(tmp_path_factory):
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkFiltersCore import vtkStaticCleanUnstructuredGrid
    from vtkmodules.vtkIOXML import vtkXMLPUnstructuredGridReader

    comm = MPI.COMM_WORLD
    d = comm.bcast(str(tmp_path_factory.mktemp("vtk")) if comm.rank == 0 else None)
    prob, ex = mms.build(comm, 2, 8, 2)
    X = prob.solve_steady()
    U = prob.local_solution(X, 0.0)
    series = VTKSeries(d, prob.layout)
    series.write(0, 0.0, U)
    series.write(1, 0.5, U)
    n_nodes = 17 * 17          # P2 on an 8x8 grid of squares: every vertex and edge midpoint
    ncells = prob.mesh.global_num_cells()
    comm.Barrier()
    if comm.rank == 0:
        pvd = open(os.path.join(d, "fields.pvd")).read()
        assert 'timestep="0.5"' in pvd and "fields_000001.pvtu" in pvd
        r = vtkXMLPUnstructuredGridReader()
        r.SetFileName(os.path.join(d, "fields", "fields_000001.pvtu"))
        r.Update()
        grid = r.GetOutput()
        assert grid.GetNumberOfCells() == ncells
        clean = vtkStaticCleanUnstructuredGrid()
        clean.SetInputData(grid)
        clean.Update()
        merged = clean.GetOutput()
        assert merged.GetNumberOfPoints() == n_nodes
        pts = vtk_to_numpy(merged.GetPoints().GetData())[:, :2]
        c = vtk_to_numpy(merged.GetPointData().GetArray("c"))
        v = vtk_to_numpy(merged.GetPointData().GetArray("v"))
        assert v.shape == (n_nodes, 3)
        c_ex = ex[0](pts, 0.0)
        assert np.abs(c - c_ex).max() < 1e-3            # the discrete solution, near the exact one
        assert set(np.unique(vtk_to_numpy(grid.GetCellData().GetArray("rank")))) == set(map(float, range(comm.size)))


def _cell_centroids(mesh):
    dm = mesh.dm
    c0, c1 = dm.getHeightStratum(0)
    return np.round(np.array([dm.computeCellGeometryFVM(c)[1][:mesh.dim] for c in range(c0, c1)]), 9)


@pytest.mark.mpi
def test_a_mesh_is_partitioned_the_same_whatever_was_partitioned_before():
    """The same mesh gets the same cells on each rank, however often it is partitioned and
    whatever was partitioned in between (core/mesh.py): PT-Scotch's random generator is per
    process (without its reset, 3 ranks gave a restart another partition), and its threads
    race (with them, 1-5 of 200 partitions differed on 2 ranks; a CI run failed on it), so
    200 repeats are checked."""
    from cellmig.core import mesh as meshmod
    comm = MPI.COMM_WORLD
    first = _lexsorted(_cell_centroids(meshmod.rectangle(comm, 24, 6)))
    differ = 0
    for repeat in range(200):
        if repeat % 50 == 0:
            for n in (7, 13, 29):
                meshmod.rectangle(comm, n, 5)
        again = _lexsorted(_cell_centroids(meshmod.rectangle(comm, 24, 6)))
        differ += not (first.shape == again.shape and np.array_equal(first, again))
    assert comm.allreduce(differ, op=MPI.SUM) == 0


def _lexsorted(points):
    return points[np.lexsort(points.T)]
