"""Figures from a run folder (history.csv, profile.csv): PNGs like the paper's."""
from __future__ import annotations

import csv
import os


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [float(r[k]) for r in rows] for k in (rows[0] if rows else {})}


def _two_panels(path, panels):
    """One PNG of two side-by-side plots; panels: (curves [(x, y, label)], xlabel, ylabel, title)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (curves, xlabel, ylabel, title) in zip(axes, panels):
        for x, y, label in curves:
            ax.plot(x, y, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        if any(label for _, _, label in curves):
            ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(run_dir: str) -> list[str]:
    out = []
    hist = os.path.join(run_dir, "history.csv")
    if os.path.exists(hist):
        h = _read(hist)
        if h and h.get("t"):
            t = [x / 3600.0 for x in h["t"]]
            out.append(_two_panels(os.path.join(run_dir, "expansion.png"), [
                ([(t, [-v for v in h["disp_left"]], "left edge (towards −x)"),
                  (t, h["disp_right"], "right edge (towards +x)")],
                 "t [h]", "edge displacement [μm]", "expansion of both edges"),
                ([(t, h["x_centroid"], None)], "t [h]", "centroid x [μm]", "net migration")]))
    prof = os.path.join(run_dir, "profile.csv")
    if os.path.exists(prof):
        pr = _read(prof)
        if pr and pr.get("x"):
            out.append(_two_panels(os.path.join(run_dir, "profile.png"), [
                ([(pr["x"], pr["sigma_xx"], None)], "x [μm]", "σ_xx [kPa]", "final stress along the midline"),
                ([(pr["x"], pr["p_x"], None)], "x [μm]", "p_x", "final polarisation")]))
    return out


def sweep_points(sweep_dir: str) -> list[tuple[str, str]]:
    """(label, folder) of every point in a sweep's summary.csv, labelled with the swept
    values as given (`xi = 2 Pa`)."""
    with open(os.path.join(sweep_dir, "summary.csv"), newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return []
    cols = list(rows[0])
    keys = cols[1:cols.index("status")]
    return [(", ".join(f"{k.split('.')[-1]} = {r[k]}" for k in keys), os.path.join(sweep_dir, r["point"])) for r in rows]


def run_labels(dirs: list[str]) -> list[str]:
    """A label per run folder: the resolved config values in which the runs differ
    (`model.material.mu = 5 kPa`), or the folder name where they do not."""
    import yaml

    from cellmig.provenance import flatten
    cfgs = []
    for d in dirs:
        try:
            with open(os.path.join(d, "config.resolved.yaml")) as fh:
                cfgs.append(flatten(yaml.safe_load(fh) or {}))
        except (OSError, yaml.YAMLError):
            cfgs.append({})
    keys = sorted({k for c in cfgs for k in c} - {"name", "description"})
    differ = [k for k in keys if len({repr(c.get(k)) for c in cfgs}) > 1]
    if not differ or len(differ) > 4:
        return [os.path.basename(os.path.normpath(d)) for d in dirs]
    return [", ".join(f"{k} = {c.get(k)}" for k in differ) for c in cfgs]


def _axes_grid(nrows, ncols):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(nrows, ncols, figsize=(5 * ncols, 3.8 * nrows), squeeze=False)
    return plt, fig, axes


def plot_compare(points: list[tuple[str, str]], path: str) -> str:
    """Runs overlaid: the extent and centroid over time, and the final σ_xx and p_x
    profiles, one colour per run, labelled. points: (label, run folder)."""
    plt, fig, axes = _axes_grid(2, 2)
    (ext, cen), (sig, pol) = axes
    for label, d in points:
        h = _read(os.path.join(d, "history.csv")) if os.path.exists(os.path.join(d, "history.csv")) else {}
        if h.get("t"):
            t = [x / 3600.0 for x in h["t"]]
            ext.plot(t, [b - a for a, b in zip(h["x_min"], h["x_max"])], label=label)
            cen.plot(t, h["x_centroid"], label=label)
        prof = os.path.join(d, "profile.csv")
        if os.path.exists(prof):
            pr = _read(prof)
            if pr.get("x"):
                sig.plot(pr["x"], pr["sigma_xx"], label=label)
                pol.plot(pr["x"], pr["p_x"], label=label)
    for ax, xl, yl, title in ((ext, "t [h]", "x_max − x_min [μm]", "extent"),
                              (cen, "t [h]", "centroid x [μm]", "net migration"),
                              (sig, "x [μm]", "σ_xx [kPa]", "final stress along the midline"),
                              (pol, "x [μm]", "p_x", "final polarisation")):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(title)
        if ax.get_lines():
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweep(sweep_dir: str, points: list[tuple[str, str]]) -> str | None:
    """Final σ_xx profiles of every completed point on one chart (the paper's Fig. 5),
    each labelled with its swept values. points: (label, run folder)."""
    plt, fig, axes = _axes_grid(1, 1)
    ax = axes[0][0]
    n = 0
    for label, d in points:
        prof = os.path.join(d, "profile.csv")
        if os.path.exists(prof):
            pr = _read(prof)
            ax.plot(pr["x"], pr["sigma_xx"], label=label)
            n += 1
    if not n:
        plt.close(fig)
        return None
    ax.set_xlabel("x [μm]")
    ax.set_ylabel("σ_xx [kPa]")
    ax.set_title("final stress along the midline")
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = os.path.join(sweep_dir, "profiles.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
