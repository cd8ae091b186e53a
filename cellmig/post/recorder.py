"""What a run folder records as the run goes: history.csv, the field series, profile.csv.

history.csv gets a row per accepted step (appended and flushed, so a killed run keeps its
rows); the field series (a registered writer, VTK by default) every `output.every` steps;
profile.csv once at the end. Only rank 0 writes the CSV files; the field writer is
collective. The recorder is given values (a summary dict, a local solution array, the
extra point/cell arrays): it computes nothing about the physics.
"""
from __future__ import annotations

import csv
import inspect
import os

import numpy as np

from cellmig.config.settings import typed_section

HISTORY_COLUMNS = ["step", "t", "dt", "newton_its", "x_min", "x_max", "x_centroid", "sigma_xx_max",
                   "disp_left", "disp_right", "area", "y_min", "y_max", "y_centroid",
                   "sigma_xx_max_x", "sigma_xx_max_y", "sigma_xx_min", "sigma_xx_min_x", "sigma_xx_min_y",
                   "propulsive_traction_max", "propulsive_traction_max_x", "propulsive_traction_max_y"]
PROFILE_COLUMNS = ["x", "X", "sigma_xx", "p_x", "u_x"]
INTEGER_COLUMNS = ("step", "newton_its")


class Recorder:
    def __init__(self, outdir: str, comm, layout, output_cfg: dict):
        self.outdir, self.comm, self.layout = outdir, comm, layout
        self.rank = comm.Get_rank()
        self.cfg = output_cfg
        self.series = None          # the field writer, once opened
        self.takes_extras = False   # whether it takes the stress, traction, E_s, J, height arrays
        self._hist = None
        self._hist_writer = None

    # -- the field series ----------------------------------------------------------------
    def open_series(self):
        """The registered field writer of `output.writer` (None when `output.fields` is off)."""
        output = typed_section("output", self.cfg)
        if self.series is None and output.fields:
            from cellmig.config import load_builtins
            from cellmig.registries import WRITERS
            load_builtins()
            self.series = WRITERS.get(output.writer)(self.outdir, self.layout)
            params = inspect.signature(self.series.write).parameters
            self.takes_extras = ("extra_point" in params and "extra_cell" in params
                                 and hasattr(self.series, "point_values"))
        return self.series

    def series_entries(self) -> list:
        return self.series.entries if self.series else []

    def restore_series(self, entries, t: float) -> None:
        """Reopen the series with the entries written up to t (a restart)."""
        self.series = None
        if self.open_series():
            self.series.restore_entries([tuple(e) for e in entries if e[0] <= t + 1e-12])

    def write_fields(self, step: int, t: float, U: np.ndarray, extras=None) -> None:
        """One entry of the series; `extras(series)` gives the (point, cell) arrays for
        writers that take them."""
        if extras is None or not self.takes_extras:
            self.series.write(step, t, U)
            return
        point, cell = extras(self.series)
        self.series.write(step, t, U, extra_point=point, extra_cell=cell)

    # -- history.csv ---------------------------------------------------------------------
    @property
    def history_path(self) -> str:
        return os.path.join(self.outdir, "history.csv")

    def open_history(self, fresh: bool) -> None:
        if self.rank != 0:
            return
        new = fresh or not os.path.exists(self.history_path)
        self._hist = open(self.history_path, "w" if new else "a", newline="")
        self._hist_writer = csv.writer(self._hist)
        if new:
            self._hist_writer.writerow(HISTORY_COLUMNS)
            self._hist.flush()

    def add_row(self, row: dict) -> None:
        """A row of history.csv (rank 0; others ignore it): missing columns are nan (0 for counts)."""
        if self.rank != 0:
            return
        self._hist_writer.writerow([int(row.get(c, 0)) if c in INTEGER_COLUMNS else repr(float(row.get(c, np.nan)))
                                    for c in HISTORY_COLUMNS])
        self._hist.flush()

    def truncate_history(self, step: int) -> None:
        """Drop rows after `step` (a run killed after its last checkpoint); appending goes on."""
        if self.rank != 0:
            return
        if self._hist:
            self._hist.close()
        with open(self.history_path) as fh:
            rows = list(csv.reader(fh))
        keep = [rows[0]] + [r for r in rows[1:] if int(r[0]) <= step]
        with open(self.history_path, "w", newline="") as fh:
            csv.writer(fh).writerows(keep)
        self._hist = open(self.history_path, "a", newline="")
        self._hist_writer = csv.writer(self._hist)

    # -- profile.csv ---------------------------------------------------------------------
    def write_profile(self, rows) -> None:
        if self.rank != 0:
            return
        with open(os.path.join(self.outdir, "profile.csv"), "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(PROFILE_COLUMNS)
            for r in rows:
                w.writerow([repr(float(v)) for v in r])

    def close(self) -> None:
        if self._hist:
            self._hist.close()
            self._hist = None
