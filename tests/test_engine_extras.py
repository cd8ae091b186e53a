"""Engine features not covered elsewhere: fieldsplit by field name, gmsh .geo files."""

import numpy as np
from mpi4py import MPI

from cellmig.core import gmsh_io
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.problem import Problem
from cellmig.core.timestepping import TimeIntegrator, TimeSettings
import mms


def test_fieldsplit_splits_by_field_name():
    """-pc_type fieldsplit with per-field options by the section's field names (c, v)."""
    prob, ex = mms.build(MPI.COMM_WORLD, 2, 8, 1, transient=True)
    X = mms.initial_vector(prob, 0.0, ex)
    opts = {"ksp_type": "gmres", "ksp_rtol": 1e-12, "pc_type": "fieldsplit", "pc_fieldsplit_type": "multiplicative",
            "fieldsplit_c_ksp_type": "preonly", "fieldsplit_c_pc_type": "lu",
            "fieldsplit_v_ksp_type": "preonly", "fieldsplit_v_pc_type": "lu"}
    ts = TimeIntegrator(prob, TimeSettings(t_end=0.1, dt=0.05, options=opts))
    ts.run(X)
    pc = ts.ts.getSNES().getKSP().getPC()
    assert pc.getType() == "fieldsplit"
    prefixes = [k.getOptionsPrefix() for k in pc.getFieldSplitSubKSP()]
    assert any(p.endswith("fieldsplit_c_") for p in prefixes) and any(p.endswith("fieldsplit_v_") for p in prefixes)
    e = mms.l2_errors(prob, prob.local_solution(X, 0.1), 0.1, ex)
    assert max(e) < 5e-3


def test_gmsh_geo_file(tmp_path):
    geo = tmp_path / "square.geo"
    geo.write_text("""
        SetFactory("OpenCASCADE");
        Rectangle(1) = {0, 0, 0, 100, 40};
        Physical Curve("rim") = {1, 2, 3, 4};
        Physical Surface("sheet") = {1};
        Mesh.MeshSizeMax = 10;
        """)
    mesh = gmsh_io.load(MPI.COMM_WORLD, str(geo), 2)
    assert mesh.boundary_regions == ["rim"] and mesh.cell_regions == ["sheet"]
    lay = FieldLayout(mesh, [Field("c", 1, 2)], [DirichletBC("c", "rim", 1.0)])
    area = mesh.comm.allreduce(float(np.abs(Problem(lay, []).assembler.wdet).sum()) if mesh.ncells else 0.0)
    assert abs(area - 4000.0) < 1e-8
