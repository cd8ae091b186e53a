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


def plot_sweep(sweep_dir: str, points: list[tuple[str, str]]) -> str | None:
    """Final σ_xx profiles of every completed point on one chart (the paper's Fig. 5)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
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
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = os.path.join(sweep_dir, "profiles.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
