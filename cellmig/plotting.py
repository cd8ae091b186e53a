"""Figures from a run folder (history.csv, profile.csv): PNGs like the paper's."""
from __future__ import annotations

import csv
import os


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [float(r[k]) for r in rows] for k in (rows[0] if rows else {})}


def plot_run(run_dir: str) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = []
    hist = os.path.join(run_dir, "history.csv")
    if os.path.exists(hist):
        h = _read(hist)
        if h and h.get("t"):
            t = [x / 3600.0 for x in h["t"]]
            fig, ax = plt.subplots(1, 2, figsize=(10, 4))
            ax[0].plot(t, [-v for v in h["disp_left"]], label="left edge (towards −x)")
            ax[0].plot(t, h["disp_right"], label="right edge (towards +x)")
            ax[0].set_xlabel("t [h]")
            ax[0].set_ylabel("edge displacement [μm]")
            ax[0].legend()
            ax[0].set_title("expansion of both edges")
            ax[1].plot(t, h["x_centroid"])
            ax[1].set_xlabel("t [h]")
            ax[1].set_ylabel("centroid x [μm]")
            ax[1].set_title("net migration")
            fig.tight_layout()
            p = os.path.join(run_dir, "expansion.png")
            fig.savefig(p, dpi=110)
            plt.close(fig)
            out.append(p)
    prof = os.path.join(run_dir, "profile.csv")
    if os.path.exists(prof):
        pr = _read(prof)
        if pr and pr.get("x"):
            fig, ax = plt.subplots(1, 2, figsize=(10, 4))
            ax[0].plot(pr["x"], pr["sigma_xx"])
            ax[0].set_xlabel("x [μm]")
            ax[0].set_ylabel("σ_xx [kPa]")
            ax[0].set_title("final stress along the midline")
            ax[1].plot(pr["x"], pr["p_x"])
            ax[1].set_xlabel("x [μm]")
            ax[1].set_ylabel("p_x")
            ax[1].set_title("final polarisation")
            fig.tight_layout()
            p = os.path.join(run_dir, "profile.png")
            fig.savefig(p, dpi=110)
            plt.close(fig)
            out.append(p)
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
