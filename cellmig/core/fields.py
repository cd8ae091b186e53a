"""Fields on a mesh: one PetscSection with one PETSc field per unknown, and Dirichlet
conditions removed from the global system.

A field is a name, a number of components and a Lagrange degree. The section is laid out
by PETSc (DMPlex createSection), so `-pc_type fieldsplit` splits by field name. Dirichlet
conditions are section constraints: constrained dofs live in local vectors only, and the
layout keeps the list of them with their node coordinates so that their values (and
rates) can be written into every local vector at time t.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from petsc4py import PETSc

from .elements import LagrangeElement
from .mesh import Mesh


from .fieldspec import BCValue, DirichletBC, Field  # noqa: F401  (what a field is: no PETSc needed)


class FieldLayout:
    """Section, local/global maps and cell → local-dof tables for a list of fields."""

    def __init__(self, mesh: Mesh, fields: Sequence[Field], bcs: Sequence[DirichletBC] = ()):
        self.mesh = mesh
        self.fields = list(fields)
        self.index = {f.name: i for i, f in enumerate(self.fields)}
        if len(self.index) != len(self.fields):
            raise ValueError("field names must be unique")
        self.elements = {f.name: LagrangeElement(mesh.dim, f.degree) for f in self.fields}
        self.bcs = list(bcs)
        for bc in self.bcs:
            if bc.field not in self.index:
                raise KeyError(f"boundary condition on unknown field {bc.field!r}")
        dm = mesh.dm
        dim = mesh.dim
        nf = len(self.fields)
        numComp = [f.ncomp for f in self.fields]
        numDof = [0] * (nf * (dim + 1))
        for i, f in enumerate(self.fields):
            numDof[i * (dim + 1) + 0] = f.ncomp
            if f.degree == 2:
                numDof[i * (dim + 1) + 1] = f.ncomp
        bcField, bcComps, bcPoints = self._constraint_sets()
        dm.setNumFields(nf)
        sec = dm.createSection(numComp, numDof, bcField=bcField or None,
                               bcComps=bcComps or None, bcPoints=bcPoints or None)
        for i, f in enumerate(self.fields):
            sec.setFieldName(i, f.name)
        dm.setLocalSection(sec)
        self.section = sec
        self.global_section = dm.getGlobalSection()
        self.lgmap = dm.getLGMap()
        self.nlocal = sec.getStorageSize()
        self.nowned = self.global_section.getConstrainedStorageSize()
        self.nglobal = mesh.comm.allreduce(self.nowned)
        self._slices: dict[str, tuple] = {}
        self._build_cell_dofs()
        self._build_bc_tables()

    # -- constraints -------------------------------------------------------------------
    def _carrier_points(self, f: Field, pts: np.ndarray) -> np.ndarray:
        m = self.mesh
        keep = (pts >= m.vStart) & (pts < m.vEnd)
        if f.degree == 2:
            keep |= (pts >= m.eStart) & (pts < m.eEnd)
        return pts[keep]

    def _constraint_sets(self):
        """Group constrained points by (field, set of constrained components)."""
        bcField, bcComps, bcPoints = [], [], []
        for i, f in enumerate(self.fields):
            masks: dict[int, int] = {}
            for bc in self.bcs:
                if bc.field != f.name:
                    continue
                comps = range(f.ncomp) if bc.components is None else bc.components
                bits = sum(1 << int(k) for k in comps)
                for p in self._carrier_points(f, self.mesh.region_points(bc.region)):
                    masks[int(p)] = masks.get(int(p), 0) | bits
            bymask: dict[int, list[int]] = {}
            for p, bits in masks.items():
                bymask.setdefault(bits, []).append(p)
            # The same number of entries on every rank keeps createSection collective-safe.
            allmasks = sorted(set().union(*self.mesh.comm.allgather(set(bymask))))
            for bits in allmasks:
                comps = [k for k in range(f.ncomp) if bits >> k & 1]
                bcField.append(i)
                bcComps.append(PETSc.IS().createGeneral(np.array(comps, dtype=PETSc.IntType), comm=PETSc.COMM_SELF))
                pts = np.array(sorted(bymask.get(bits, [])), dtype=PETSc.IntType)
                bcPoints.append(PETSc.IS().createGeneral(pts, comm=PETSc.COMM_SELF))
        return bcField, bcComps, bcPoints

    # -- dof tables ----------------------------------------------------------------------
    def point_offsets(self, field: str, points: np.ndarray) -> np.ndarray:
        i = self.index[field]
        sec = self.section
        return np.fromiter((sec.getFieldOffset(int(p), i) for p in points), dtype=np.int64, count=len(points))

    def _build_cell_dofs(self):
        m = self.mesh
        self.cell_dofs = {}
        self.node_points = {}
        for f in self.fields:
            pts = m.cell_vertices if f.degree == 1 else np.hstack([m.cell_vertices, m.cell_edges])
            self.node_points[f.name] = pts
            uniq, inv = np.unique(pts, return_inverse=True)
            off = self.point_offsets(f.name, uniq)[inv.reshape(pts.shape)]      # (nc, nb)
            dofs = off[:, :, None] + np.arange(f.ncomp)[None, None, :]         # (nc, nb, ncomp)
            self.cell_dofs[f.name] = dofs.reshape(len(pts), -1).astype(PETSc.IntType)

    def point_coords(self, points: np.ndarray) -> np.ndarray:
        """Coordinates of vertex points and of edge midpoints (1D: the cell midpoint)."""
        m = self.mesh
        out = np.empty((len(points), m.dim))
        isv = (points >= m.vStart) & (points < m.vEnd)
        out[isv] = m.vertex_coords[points[isv] - m.vStart]
        if (~isv).any():   # an edge's (1D: a cell's) cone is its two vertices
            cone = np.array([m.dm.getCone(int(p)) for p in points[~isv]])
            out[~isv] = m.vertex_coords[cone - m.vStart].mean(axis=1)
        return out

    def owned(self, points: np.ndarray) -> np.ndarray:
        """Mask of the points this rank owns (the global section marks ghosts negative)."""
        g = self.global_section
        return np.fromiter((g.getDof(int(p)) >= 0 for p in points), dtype=bool, count=len(points))

    def owned_node_values(self, field: str, U: np.ndarray):
        """Coordinates (n, dim) and values (n, ncomp) of a field at the nodes this rank owns."""
        idx, xy, pts = self.field_slices_of_local(field)
        mask = self.owned(pts)
        return xy[mask], U[idx[mask]]

    def _build_bc_tables(self):
        """For each BC: the local dof indices it sets, their node coordinates and comps."""
        self.bc_tables = []
        for bc in self.bcs:
            f = self.fields[self.index[bc.field]]
            # (return_counts: plain np.unique imports numpy.ma to test for a mask, a cost at every start)
            pts = np.unique(self._carrier_points(f, self.mesh.region_points(bc.region)), return_counts=True)[0]
            comps = np.arange(f.ncomp) if bc.components is None else np.asarray(bc.components, int)
            off = self.point_offsets(f.name, pts)
            idx = (off[:, None] + comps[None, :]).astype(np.int64)
            self.bc_tables.append((bc, idx, self.point_coords(pts), comps))
        # the values and rates of conditions that do not depend on t, made once (every
        # residual and Jacobian writes them): {(table index, rates): array}
        self._bc_constant = {}
        for i, (bc, idx, x, comps) in enumerate(self.bc_tables):
            if len(idx) and not callable(bc.value):
                self._bc_constant[(i, False)] = np.array(bc.values(x, 0.0, len(comps)))
                if bc.rate is None or not callable(bc.rate):
                    self._bc_constant[(i, True)] = np.array(bc.rates(x, 0.0, len(comps)))
        # where the conditions set disjoint dofs (their order then does not matter), the
        # constant ones are written in one assignment, and the loop goes over the tables that
        # depend on t only: {rates: (indices, values, the other tables)} (on a 1D strip's
        # residual, 10 of its ≈ 200 µs were this loop's)
        self._bc_merged = None
        every = np.sort(np.concatenate([idx.ravel() for _, idx, _, _ in self.bc_tables])) if self.bc_tables else \
            np.zeros(0, np.int64)
        if not (every[1:] == every[:-1]).any():
            merged = {}
            for rates in (False, True):
                keys = [i for i, (_, idx, _, _) in enumerate(self.bc_tables) if len(idx) and (i, rates) in self._bc_constant]
                rest = [i for i, (_, idx, _, _) in enumerate(self.bc_tables) if len(idx) and (i, rates) not in self._bc_constant]
                idx = np.concatenate([self.bc_tables[i][1].ravel() for i in keys]) if keys else np.zeros(0, np.int64)
                vals = np.concatenate([np.broadcast_to(self._bc_constant[(i, rates)], self.bc_tables[i][1].shape).ravel()
                                       for i in keys]) if keys else np.zeros(0)
                merged[rates] = (idx, vals, rest)
            self._bc_merged = merged

    def insert_bc(self, local: np.ndarray, t: float, rates: bool = False) -> None:
        """Write Dirichlet values (or their time rates) into a local array, in place."""
        const = self._bc_constant
        tables = range(len(self.bc_tables))
        if self._bc_merged is not None:          # the constant ones at once, then the others
            idx, vals, tables = self._bc_merged[rates]
            local[idx] = vals
        for i in tables:
            bc, idx, x, comps = self.bc_tables[i]
            if len(idx) == 0:
                continue
            v = const.get((i, rates))
            if v is None:
                v = bc.rates(x, t, len(comps)) if rates else bc.values(x, t, len(comps))
            local[idx] = v

    def field_slices_of_local(self, field: str):
        """Local dof indices of a field (all its nodes, any order), their coordinates and points.

        Built once per field (a Python loop over points) and kept: diagnostics ask every step."""
        if field not in self._slices:
            self._slices[field] = self._field_slices(field)
        return self._slices[field]

    def _field_slices(self, field: str):
        i = self.index[field]
        f = self.fields[i]
        m = self.mesh
        pts = np.arange(m.vStart, m.vEnd)
        if f.degree == 2:
            pts = np.concatenate([pts, np.arange(m.eStart, m.eEnd) if m.dim > 1 else np.arange(m.cStart, m.cEnd)])
        off = self.point_offsets(f.name, pts)
        idx = off[:, None] + np.arange(f.ncomp)[None, :]
        return idx, self.point_coords(pts), pts
