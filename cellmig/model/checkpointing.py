"""Checkpoints of a run and the time integrator's state kept between runs.

A checkpoint (checkpoints/last.h5, or last.npz where PETSc has no HDF5; the containers are
cellmig.core.checkpoint's) holds the solution, the integrator's previous solutions and step
state (so a restart continues the same step sequence), the internal variables at quadrature
points, t, step and the entries of the field series. Reading is collective and raises the
same CheckpointError on every rank for a file that does not fit the scene or is damaged
(every dataset's checksum is checked); a file written before checksums is read with a warning.
"""
from __future__ import annotations

import sys

from cellmig.core import checkpoint
from cellmig.core.checkpoint import CheckpointError  # noqa: F401  (callers catch it from here)


class Checkpointer:
    """Checkpoints of one Problem on its mesh. `keep`/`forget` hold the integrator state
    between runs (copies of its vectors); `live` is the integrator of the run in progress."""

    def __init__(self, problem, comm):
        self.problem, self.comm = problem, comm
        self.kept: dict | None = None
        self.live = None

    def cell_keys(self):
        """Cell centroids, the same bits on every partition: the keys of internal variables."""
        from cellmig.core.checkpoint_h5 import canonical_centroids
        return canonical_centroids(self.problem.mesh.cell_vertex_coords())

    # -- the integrator's state ----------------------------------------------------------
    def snapshot(self) -> dict | None:
        """The integrator's state now: live while running, else the one kept after the last run."""
        return self.live.export_state() if self.live is not None else self.kept

    def keep(self, integrator) -> None:
        """Copy the state out of an integrator about to be destroyed (a later run continues it)."""
        st = integrator.export_state()
        self.forget()
        self.kept = {**st, "vectors": [v.copy() for v in st["vectors"]]}

    def forget(self) -> None:
        for v in (self.kept or {}).get("vectors", []):
            v.destroy()
        self.kept = None

    # -- files ---------------------------------------------------------------------------
    def write(self, path: str | None, U, t: float, step: int, series: list) -> str | None:
        """Write the checkpoint of local solution U at (t, step) (collective)."""
        st = self.snapshot()
        vectors = {"solution": U}
        integ_meta = None
        if st is not None:
            integ_meta = {k: v for k, v in st.items() if k != "vectors"}
            for i, (ti, v) in enumerate(zip(st.get("times", []), st["vectors"])):
                # "history{i}": the file format's name of the integrator's i-th previous solution
                vectors[f"history{i}"] = self.problem.local_solution(v, ti)
        meta = {"t": t, "step": step, "series": series, "integrator": integ_meta}
        path = self.comm.bcast(path, root=0)
        return checkpoint.write(path, self.comm, self.problem.layout, vectors, self.problem.internal_variables(),
                                self.cell_keys(), meta)

    def read(self, path: str, X, integrator_for) -> dict:
        """Restore X, the internal variables and the integrator state from `path`; returns the
        record (t, step, series). `integrator_for(record)` makes an integrator of this config
        continuing from the record, which must accept the saved state (the same scheme):
        checked here, before any step."""
        shapes = {k: v.shape for k, v in self.problem.internal_variables().items()}
        meta, vectors, cells = checkpoint.read(path, self.comm, self.problem.layout, self.cell_keys(), shapes)
        if not meta.get("verified", True) and self.comm.Get_rank() == 0:
            sys.stderr.write(f"warning: checkpoint {path}: written without checksums (by an older cellmig), so "
                             "its data cannot be verified\n")
            sys.stderr.flush()
        try:
            self.problem.set_internal_variables(cells)
        except ValueError as exc:
            raise CheckpointError(f"checkpoint {path}: {exc}") from None
        self.problem.set_global(X, vectors["solution"])
        st = meta.get("integrator")
        if st is not None:
            vecs = []
            for i in range(len(st.get("times", []))):
                v = self.problem.create_global()
                self.problem.set_global(v, vectors[f"history{i}"])
                vecs.append(v)
            self.forget()
            self.kept = {**st, "vectors": vecs}
            probe = integrator_for(meta)
            try:
                probe.import_state(self.kept)
            except ValueError as exc:
                raise CheckpointError(f"checkpoint {path}: {exc}") from None
            finally:
                probe.destroy()
        return meta
