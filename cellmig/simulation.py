"""One run of a scene: set-up, time stepping, and everything a run folder holds.

The path of a run (DESIGN.md): resolved config → mesh → fields and conditions → terms →
Problem → TS; after each accepted step a history row (appended, flushed), fields every
`output.every` steps (.pvd rewritten each time), a checkpoint every
`output.checkpoint_every` steps, and at the end the midline profile and the figures.
Every rank makes the same collective calls in the same order; only rank 0 writes the
CSV/JSON files and prints.
"""
from __future__ import annotations

import csv
import os
import time

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

from cellmig import diagnostics
from cellmig.core import checkpoint
from cellmig.core.fields import FieldLayout
from cellmig.core.problem import Problem
from cellmig.core.timestepping import StepFailure, TimeIntegrator, TimeSettings
from cellmig.model import (build_mesh, build_parts, check_substrate_finite, conditions, fields_for,
                           free_boundary, terms_for)

HISTORY_COLUMNS = ["step", "t", "dt", "newton_its", "x_min", "x_max", "x_centroid", "sigma_xx_max",
                   "disp_left", "disp_right", "area", "y_min", "y_max", "y_centroid",
                   "sigma_xx_max_x", "sigma_xx_max_y", "sigma_xx_min", "sigma_xx_min_x", "sigma_xx_min_y",
                   "propulsive_traction_max", "propulsive_traction_max_x", "propulsive_traction_max_y"]
PROFILE_COLUMNS = ["x", "X", "sigma_xx", "p_x", "u_x"]


class Interrupted(RuntimeError):
    pass


def _timed_output(method):
    """Adds the seconds a method takes to the simulation's output_seconds (run.json)."""
    import functools

    @functools.wraps(method)
    def wrapper(self, *a, **kw):
        t0 = time.perf_counter()
        try:
            return method(self, *a, **kw)
        finally:
            self.output_seconds = getattr(self, "output_seconds", 0.0) + time.perf_counter() - t0
    return wrapper


class Simulation:
    def __init__(self, cfg: dict, outdir: str | None = None, comm=MPI.COMM_WORLD, quiet: bool = True,
                 log=None):
        self.cfg = cfg
        self.comm = comm
        self.rank = comm.Get_rank()
        self.outdir = outdir
        self.quiet = quiet
        self._log = log
        dom, model, disc = cfg["domain"], cfg["model"], cfg.get("discretisation", {})
        pcomm = PETSc.Comm(comm)
        self.mesh = build_mesh(pcomm, dom)
        self.reference_box = self.mesh.bounding_box()   # the undeformed extent, for edge displacements
        self.parts = build_parts(model)
        check_substrate_finite(self.mesh, self.parts.substrate)
        dim = self.mesh.dim
        if self.parts.reduction.dim != dim:
            raise ValueError(f"reduction {model['reduction']['type']!r} is {self.parts.reduction.dim}D "
                             f"but the domain is {dim}D")
        self.mechanics = model.get("mechanics", True)
        fields = fields_for(self.parts, dim, int(disc.get("degree", 1)), disc.get("pressure_degree"))
        if not self.mechanics:
            fields = [f for f in fields if f.name == "p"]
        bcs = [bc for bc in conditions(self.mesh, dom, self.parts) if any(f.name == bc.field for f in fields)]
        self.layout = FieldLayout(self.mesh, fields, bcs)
        terms = terms_for(self.parts, dim, self.mechanics, free_boundary(self.mesh, dom, self.parts.reduction))
        self.problem = Problem(self.layout, terms, disc.get("quadrature_degree"))
        self.X = self.problem.create_global()
        self._initial_state()
        self.t, self.step = 0.0, 0
        self._integrator_state = None      # kept between runs and from a checkpoint
        self.integrator = None
        self.series = None
        self._stop = False
        self.warnings = []
        self._check_resolution()
        from cellmig import scene_warnings
        self.warnings += scene_warnings.at_start(self)

    def _initial_state(self):
        """u = 0, p = 0 inside (the edge values come from the conditions), and the
        reduction's constant initial values (Reduction.initial_values: for the solid the
        pressure that makes the rest state stress-free, Π0 = ∂Ψ/∂F(I)_zz, μ for
        neo-Hookean: a consistent initial value of the algebraic variable)."""
        init = self.parts.reduction.initial_values(self.parts.material) if self.mechanics else {}
        init = {k: v for k, v in init.items() if k in self.layout.index}
        if not init:
            return
        U = np.zeros(self.layout.nlocal)
        for name, value in init.items():
            idx, _, _ = self.layout.field_slices_of_local(name)
            U[idx] = value
        lv = self.problem.dm.createLocalVec()
        lv.setArray(U)
        self.problem.dm.localToGlobal(lv, self.X, addv=PETSc.InsertMode.INSERT)
        lv.destroy()

    # -- messages ------------------------------------------------------------------------
    def log(self, msg: str) -> None:
        if self.rank == 0:
            if self._log:
                self._log(msg)
            elif not self.quiet:
                print(msg, flush=True)

    def _check_resolution(self):
        """Warn where the mesh cannot resolve the polarisation boundary layer √(κ t)."""
        tcfg = self.cfg["time"]
        kappa = self.parts.flow.kappa if hasattr(self.parts.flow, "kappa") else None
        if kappa is None:
            return
        h = self.mesh.max_cell_size()
        t_first = float(tcfg["dt"])
        ell = np.sqrt(kappa * t_first)
        deg = int(self.cfg.get("discretisation", {}).get("degree", 1))
        if h / deg > ell:
            w = (f"cell size {h:.3g} um (P{deg}) exceeds the polarisation boundary layer sqrt(kappa*dt) = "
                 f"{ell:.3g} um of the first step: early edge values are under-resolved")
            self.warnings.append(w)   # the runner logs them
        method = tcfg.get("method", "beuler")
        if method == "cn" or (method == "theta" and float(tcfg.get("theta", 0.5)) < 1.0):
            self.warnings.append("Crank-Nicolson / theta < 1 does not damp the jump of p at the leading edges at "
                                 "t = 0: expect oscillations near the edges (backward Euler and BDF damp them)")
        if self.mechanics:
            self.warnings += self.parts.reduction.discretisation_warnings({f.name: f.degree for f in self.layout.fields})

    def _check_substrate(self, s):
        """Warn once per kind when the monolayer leaves the substrate's physical range or its data."""
        if not self.mechanics:
            return
        from cellmig import scene_warnings
        self._warned = getattr(self, "_warned", set())
        for w in scene_warnings.during_run(self, s, self._warned):
            self.warnings.append(w)
            self.log("warning: " + w)

    # -- state ---------------------------------------------------------------------------
    def local_state(self) -> np.ndarray:
        return self.problem.local_solution(self.X, self.t)

    def summary(self, U=None, state=None) -> dict:
        U = self.local_state() if U is None else U
        if not self.mechanics:
            return {}
        s = diagnostics.summary(self, U, state)
        lo, hi = self.reference_box
        s["disp_left"] = s["x_min"] - lo[0]
        s["disp_right"] = s["x_max"] - hi[0]
        return s

    # -- run -----------------------------------------------------------------------------
    def time_settings(self, t_end: float) -> TimeSettings:
        tc = self.cfg["time"]
        sc = self.cfg.get("solver", {})
        return TimeSettings(
            t_start=self.t, t_end=t_end, dt=float(tc["dt"]), method=tc.get("method", "beuler"),
            order=int(tc.get("order", 2)), theta=float(tc.get("theta", 0.5)),
            adaptive=bool(tc.get("adaptive", False)), atol=float(tc.get("atol", 1e-4)),
            rtol=float(tc.get("rtol", 1e-4)), dt_min=tc.get("dt_min"), dt_max=tc.get("dt_max"),
            line_search=sc.get("line_search", "bt"), snes_rtol=float(sc.get("snes_rtol", 1e-10)),
            snes_atol=float(sc.get("snes_atol", 1e-10)), snes_max_it=int(sc.get("snes_max_it", 25)),
            options=dict(sc.get("petsc_options", {}) or {}),
        )

    def run(self, t_end: float | None = None, on_step=None, stops=()) -> dict:
        """Integrate to t_end (default: time.end). on_step(sim, step, t, dt, its) after each step."""
        t_end = float(self.cfg["time"]["end"] if t_end is None else t_end)
        ocfg = self.cfg.get("output", {})
        every = int(ocfg.get("every", 10))
        ck_every = int(ocfg.get("checkpoint_every", 0) or 0)
        write = self.outdir is not None
        if write and self.series is None and ocfg.get("fields", True):
            self.series = self._writer()
        if write and self.step == 0:
            self._history_open(fresh=True)
            self._record(0, 0.0, 0, self.local_state())
            if self.series:
                self._write_fields()
        ts = TimeIntegrator(self.problem, self.time_settings(t_end))
        if self._integrator_state is not None:
            ts.import_state(self._integrator_state)    # continue the step history (a restart)
        self.integrator = ts
        self.petsc_options = ts.options_in_force     # for run.json: what PETSc was told, and by whom
        start = time.perf_counter()
        step0 = self.step

        def monitor(step, t, dt, Xv, its):
            """After each accepted step; returns True to stop the run."""
            if step == 0:
                return False
            self.step = step0 + step
            self.t = t
            U = self.local_state()
            flags = np.zeros(2)
            self.comm.Allreduce(np.array([float(self._stop), float(not np.isfinite(U).all())]), flags, op=MPI.MAX)
            if flags[1]:
                # stop at this step; the failure is reported once the integrator returns
                self._failure = f"NaN or inf in the state at step {self.step} (t = {t:.6g} s)"
                return True
            state = self.problem.assembler.state(t, U, None) if self.mechanics else None
            self._check_substrate(state)
            if write:
                self._record(self.step, dt, its, U, state)
                last = abs(t - t_end) <= 1e-9 * max(1.0, abs(t_end))
                if self.series and (self.step % every == 0 or last):
                    self._write_fields(U)
                if ck_every and self.step % ck_every == 0:
                    self.checkpoint()
            if on_step:
                on_step(self, self.step, t, dt, its)
            if flags[0]:
                self._interrupted = True
                return True
            return False

        self._interrupted = False
        self._failure = None
        self.krylov_iterations_before = getattr(self, "krylov_iterations", 0)
        collective_end = False
        try:
            info = ts.run(self.X, monitor, stops)
            collective_end = True
        except StepFailure as exc:
            collective_end = True          # every rank fails the same step
            raise StepFailure(f"{exc} (after step {self.step})") from None
        finally:
            # what PETSc actually used, read from its objects before they go (run.json)
            from cellmig.provenance import solver_info
            self.solver_info = solver_info(ts.ts)
            self.krylov_iterations = self.krylov_iterations_before + int(ts.stepper.getKSPIterations())
            self.dt_min = ts.dt_min
            # keeping the integrator's state and destroying the TS are collective (vectors;
            # MUMPS ends its instance on every rank): after an error on one rank only, the
            # others are waiting elsewhere and the run is about to be aborted, so leave them
            if collective_end or self.comm.Get_size() == 1:
                self._keep_integrator_state(ts)
                self.integrator = None
                ts.destroy()
        info["wall"] = time.perf_counter() - start
        info["steps_taken"] = self.step - step0
        if self._failure:
            raise StepFailure(self._failure)
        if self._interrupted:
            raise Interrupted("stopped by a signal")
        return info

    # -- outputs -------------------------------------------------------------------------
    def _writer(self):
        from cellmig.registries import WRITERS, load_builtins
        load_builtins()
        writer = WRITERS.get(self.cfg.get("output", {}).get("writer", "vtk"))(self.outdir, self.layout)
        # the stress, traction, E_s, J and height arrays go to writers that take extra arrays
        import inspect
        params = inspect.signature(writer.write).parameters
        self._writer_takes_extras = "extra_point" in params and "extra_cell" in params and hasattr(writer, "point_values")
        return writer

    def _history_open(self, fresh: bool):
        if self.rank != 0:
            return
        path = os.path.join(self.outdir, "history.csv")
        new = fresh or not os.path.exists(path)
        self._hist = open(path, "w" if new else "a", newline="")
        self._hist_writer = csv.writer(self._hist)
        if new:
            self._hist_writer.writerow(HISTORY_COLUMNS)
            self._hist.flush()

    @_timed_output
    def _record(self, step, dt, its, U, state=None):
        s = self.summary(U, state)
        if self.rank == 0:
            row = {"step": step, "t": self.t, "dt": dt, "newton_its": its, **s}
            self._hist_writer.writerow([repr(float(row.get(c, np.nan))) if c not in ("step", "newton_its")
                                        else int(row.get(c, 0)) for c in HISTORY_COLUMNS])
            self._hist.flush()
        self.last_summary = s

    @_timed_output
    def _write_fields(self, U=None):
        U = self.local_state() if U is None else U
        if not (self.mechanics and self._writer_takes_extras):
            self.series.write(self.step, self.t, U)
            return
        from cellmig import mechanics
        self.series.write(self.step, self.t, U, extra_point=mechanics.point_arrays(self, U, self.series),
                          extra_cell=mechanics.cell_arrays(self, U))

    @_timed_output
    def write_profile(self, n: int = 201):
        if not self.mechanics:
            return None
        rows = diagnostics.profile(self, self.local_state(), n)
        if self.rank == 0 and self.outdir:
            with open(os.path.join(self.outdir, "profile.csv"), "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(PROFILE_COLUMNS)
                for r in rows:
                    w.writerow([repr(float(v)) for v in r])
        return rows

    def close(self):
        if self.rank == 0 and getattr(self, "_hist", None):
            self._hist.close()
            self._hist = None

    # -- checkpoints ---------------------------------------------------------------------
    def _integrator_snapshot(self) -> dict | None:
        """The integrator's state now: live while running, else the one kept after the last run."""
        integ = getattr(self, "integrator", None)
        if integ is not None:
            return integ.export_state()
        return self._integrator_state

    @_timed_output
    def checkpoint(self) -> str | None:
        """Write checkpoints/last.h5 (last.npz where PETSc has no HDF5; cellmig.core.checkpoint): the solution, the previous
        solutions and step state of the integrator (a restart continues the same step
        sequence), internal variables at quadrature points, t, step and the output series."""
        st = self._integrator_snapshot()
        vectors = {"solution": self.local_state()}
        integ_meta = None
        if st is not None:
            integ_meta = {k: v for k, v in st.items() if k != "vectors"}
            for i, (ti, v) in enumerate(zip(st.get("times", []), st["vectors"])):
                vectors[f"history{i}"] = self.problem.local_solution(v, ti)
        a = self.problem.assembler
        cent = self._cell_keys()
        meta = {"t": self.t, "step": self.step, "series": self.series.entries if self.series else [],
                "integrator": integ_meta}
        path = checkpoint.default_path(os.path.join(self.outdir, "checkpoints")) if self.outdir else None
        path = self.comm.bcast(path, root=0)
        return checkpoint.write(path, self.comm, self.layout, vectors, dict(a.history), cent, meta)

    def restore(self, path: str):
        """Continue from a checkpoint (collective). Raises checkpoint.CheckpointError, on every
        rank, if the file is unreadable or does not fit this scene."""
        a = self.problem.assembler
        cent = self._cell_keys()
        meta, vectors, cells = checkpoint.read(path, self.comm, self.layout, cent,
                                               {k: v.shape for k, v in a.history.items()})
        for k, v in cells.items():
            a.history[k] = v
        self._to_global(vectors["solution"], self.X)
        self.t, self.step = float(meta["t"]), int(meta["step"])
        st = meta.get("integrator")
        if st is not None:
            vecs = []
            for i in range(len(st.get("times", []))):
                v = self.problem.create_global()
                self._to_global(vectors[f"history{i}"], v)
                vecs.append(v)
            self._drop_integrator_state()
            self._integrator_state = {**st, "vectors": vecs}
            # the scheme must be the one this config steps with (collective, before any step)
            probe = TimeIntegrator(self.problem, self.time_settings(float(self.cfg["time"]["end"])))
            try:
                probe.import_state(self._integrator_state)
            except ValueError as exc:
                raise checkpoint.CheckpointError(f"checkpoint {path}: {exc}") from None
            finally:
                probe.destroy()
        if self.outdir and self.cfg.get("output", {}).get("fields", True):
            self.series = self._writer()
            self.series.restore_entries([tuple(e) for e in meta["series"] if e[0] <= self.t + 1e-12])
        if self.outdir:
            self._history_open(fresh=False)
            self._truncate_history()

    def _cell_keys(self) -> np.ndarray:
        """Cell centroids, the same bits on every partition: the keys of internal variables."""
        from cellmig.core.checkpoint_h5 import canonical_centroids
        return canonical_centroids(self.mesh.cell_vertex_coords())

    def _to_global(self, U: np.ndarray, X: PETSc.Vec) -> None:
        lv = self.problem.dm.createLocalVec()
        lv.setArray(U)
        self.problem.dm.localToGlobal(lv, X, addv=PETSc.InsertMode.INSERT)
        lv.destroy()

    def _keep_integrator_state(self, integ: TimeIntegrator) -> None:
        """Copy the state out of an integrator about to be destroyed (a later run continues it)."""
        st = integ.export_state()
        self._drop_integrator_state()
        self._integrator_state = {**st, "vectors": [v.copy() for v in st["vectors"]]}

    def _drop_integrator_state(self) -> None:
        st = getattr(self, "_integrator_state", None)
        for v in (st or {}).get("vectors", []):
            v.destroy()
        self._integrator_state = None

    def _truncate_history(self):
        """Drop history rows after the checkpoint (a run killed after its last checkpoint)."""
        if self.rank != 0:
            return
        path = os.path.join(self.outdir, "history.csv")
        self._hist.close()
        rows = list(csv.reader(open(path)))
        keep = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= self.step]
        with open(path, "w", newline="") as fh:
            csv.writer(fh).writerows(keep)
        self._hist = open(path, "a", newline="")
        self._hist_writer = csv.writer(self._hist)

    def destroy(self):
        self.close()
        self._drop_integrator_state()
        self.X.destroy()
        self.problem.destroy()
