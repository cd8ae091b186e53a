"""Figures from a run folder (history.csv, profile.csv, final_cells.npz): PNGs like the paper's.

    expansion.png   edge displacements, net migration (centroid) and σ_xx max against time
                    (the paper's Fig. 2b/4b)
    profile.png     the final σ_xx along the midline as the discretisation has it (the cell
                    values at the cells' centres, from final_cells.npz) and the polarisation
    monolayer.png   2D runs: the final deformed monolayer coloured by σ_xx, p as arrows,
                    and its outline at several times

expansion.png and profile.png are line charts drawn with Pillow (cellmig/post/charts.py: no
matplotlib, whose import alone would be most of a default run); the map, the comparison
and the sweep figures with matplotlib's Agg canvas directly (no pyplot, no layout engine:
fixed margins). An axis whose data vary by less than a physically meaningful span
(`MIN_SPAN`: 1 μm for positions, 1 Pa for stresses) is shown over that span, so that
round-off (±3e-14 μm of a centroid that does not move) is drawn as the flat line it is.
"""
from __future__ import annotations

import csv
import os

# the smallest y-span drawn for each quantity (internal units: μm, kPa, and p is of order 1)
MIN_SPAN = {"um": 1.0, "kPa": 1e-3, "p": 1e-3}


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: [float(r[k]) if r[k] not in ("", None) else float("nan") for r in rows] for k in (rows[0] if rows else {})}


def _figure(nrows, ncols, width=4.6, height=3.6, right_in=0.25):
    """A Figure on an Agg canvas with fixed margins (no tight_layout: it draws the figure
    once more per call)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width * ncols, height * nrows))
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    fig.subplots_adjust(left=0.8 / (width * ncols), right=1 - right_in / (width * ncols), bottom=0.55 / (height * nrows),
                        top=1 - 0.45 / (height * nrows), wspace=0.32, hspace=0.38)
    return fig, axes


def _save(fig, path):
    tmp = path + ".tmp.png"
    # zlib level 1: faster than the default level 6, for files slightly larger
    fig.savefig(tmp, dpi=100, pil_kwargs={"compress_level": 1})
    os.replace(tmp, path)
    return path


def clamp_span(ax, values, min_span):
    """y-limits spanning at least min_span around the data (round-off is not a signal)."""
    import math
    vals = [v for v in values if isinstance(v, float) and math.isfinite(v)]
    if not vals:
        return
    lo, hi = min(vals), max(vals)
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * min_span, mid + 0.5 * min_span)


def _label(ax, xlabel, ylabel, title):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    # a fixed title position: matplotlib's automatic one measures every tick label's box
    # first (a quarter of the drawing time of expansion.png)
    ax.set_title(title, fontsize=10, y=1.0, pad=6.0)


def _final_cells(run_dir):
    p = os.path.join(run_dir, "final_cells.npz")
    if not os.path.exists(p):
        return None
    import numpy as np
    try:
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None


def plot_run(run_dir: str) -> list[str]:
    """The run folder's figures: expansion.png and profile.png (cellmig/post/charts.py, no
    matplotlib), and for a 2D run monolayer.png (matplotlib)."""
    out = []
    hist = os.path.join(run_dir, "history.csv")
    if os.path.exists(hist):
        h = _read(hist)
        if h and h.get("t"):
            out.append(plot_expansion(h, os.path.join(run_dir, "expansion.png")))
    prof = os.path.join(run_dir, "profile.csv")
    fs = _final_cells(run_dir)
    if os.path.exists(prof):
        pr = _read(prof)
        if pr and pr.get("x"):
            out.append(plot_profile(pr, fs, os.path.join(run_dir, "profile.png")))
    if fs is not None and fs["X"].shape[-1] == 2 and fs["X"].shape[1] == 3:
        out.append(plot_monolayer(fs, os.path.join(run_dir, "monolayer.png")))
    return out


def expansion_panels(h) -> list:
    """expansion.png's three panels from history.csv's columns."""
    from cellmig.post.charts import Panel
    t = [x / 3600.0 for x in h["t"]]
    edges = Panel("expansion of both edges", "t [h]", "edge displacement [μm]", MIN_SPAN["um"])
    edges.line(t, [-v for v in h["disp_left"]], label="left edge (towards −x)")
    edges.line(t, h["disp_right"], label="right edge (towards +x)")
    cen = Panel("net migration", "t [h]", "centroid x [μm]", MIN_SPAN["um"])
    cen.line(t, h["x_centroid"])
    smax = Panel("largest stress", "t [h]", "max σ_xx [kPa]", MIN_SPAN["kPa"])
    smax.line(t, h["sigma_xx_max"])
    return [edges, cen, smax]


def plot_expansion(h, path):
    from cellmig.post.charts import render
    return render(expansion_panels(h), path)


def cell_profile(fs):
    """(x, σ_xx) of the cells the midline crosses, at their current centres, sorted by x
    (1D: every cell). From final_cells.npz's cell values: what the discretisation holds."""
    import numpy as np
    X, x, sig = fs["X"], fs["x"], fs["sigma"][:, 0, 0]
    d = X.shape[-1]
    keep = np.ones(len(X), bool)
    for k in range(1, d):          # cells the reference midline (y = mid, z = mid) passes through
        lo, hi = X[..., k].min(), X[..., k].max()
        mid = 0.5 * (lo + hi)
        keep &= (X[..., k].min(axis=1) <= mid) & (X[..., k].max(axis=1) >= mid)
    xc = x[keep, :, 0].mean(axis=1)
    order = np.argsort(xc, kind="stable")
    return xc[order], sig[keep][order]


def profile_panels(pr, fs) -> list:
    """profile.png's two panels: the cells' σ_xx at their centres (or, without
    final_cells.npz, profile.csv's points as a line) and p_x."""
    from cellmig.post.charts import Panel
    sig = Panel("final stress along the midline", "x [μm]", "σ_xx [kPa]", MIN_SPAN["kPa"])
    if fs is not None:
        xc, sc = cell_profile(fs)
        sig.line(xc, sc, label="cell values at cell centres", marker=True, width=0.8)
    else:
        sig.line(pr["x"], pr["sigma_xx"])
    pol = Panel("final polarisation", "x [μm]", "p_x", MIN_SPAN["p"])
    pol.line(pr["x"], pr["p_x"])
    return [sig, pol]


def plot_profile(pr, fs, path):
    from cellmig.post.charts import render
    return render(profile_panels(pr, fs), path)


def plot_monolayer(fs, path, max_arrows=400):
    """The final deformed monolayer coloured by σ_xx, p as arrows at (a subset of) the
    vertices, and the outline at the times of final_cells.npz."""
    import numpy as np
    from matplotlib.collections import LineCollection, PolyCollection
    x, sig, p = fs["x"], fs["sigma"][:, 0, 0], fs["p"]
    span = np.ptp(x.reshape(-1, 2), axis=0)
    aspect = span[1] / max(span[0], 1e-12)
    stretched = aspect < 0.15          # a strip: y drawn stretched, else it is a line
    fig, ((ax,),) = _figure(1, 1, width=8.0, height=3.2 if stretched else min(8.0, 7.0 * aspect) + 1.2, right_in=0.3)
    vmax = float(np.abs(sig).max()) or 1.0
    pc = PolyCollection(x, array=sig, cmap="RdBu_r", edgecolors="face", linewidths=0.3)
    pc.set_clim(-vmax, vmax)
    ax.add_collection(pc)
    fig.colorbar(pc, ax=ax, label="σ_xx [kPa]", fraction=0.04, pad=0.02, shrink=0.9)
    if "outline_x" in fs:
        ts, segs = fs["outline_t"], fs["outline_x"]
        from matplotlib import colormaps
        cmap = colormaps["Greys"]
        for k, (t, s) in enumerate(zip(ts, segs)):
            shade = 0.35 + 0.65 * k / max(1, len(ts) - 1)
            ax.add_collection(LineCollection(s, colors=[cmap(shade)], linewidths=0.8,
                                             label=f"outline at t = {t / 3600:.3g} h" if k in (0, len(ts) - 1) else None))
    # p at the vertices (each once), at most max_arrows of them, evenly picked
    pts, first = np.unique(fs["X"].reshape(-1, 2), axis=0, return_index=True)
    xv, pv = x.reshape(-1, 2)[first], p.reshape(-1, p.shape[-1])[first, :2]
    pick = np.linspace(0, len(xv) - 1, min(max_arrows, len(xv))).astype(int)
    ax.quiver(xv[pick, 0], xv[pick, 1], pv[pick, 0], pv[pick, 1], color="k", width=0.002, scale=30,
              label="polarisation p")
    if not stretched:
        ax.set_aspect("equal")
    ax.autoscale_view()
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.06), ncol=3, frameon=False)
    _label(ax, "x [μm]", "y [μm]" + (" (stretched)" if stretched else ""), "")
    ax.text(1.0, 1.02, f"deformed monolayer at t = {float(fs['t']) / 3600:.3g} h", transform=ax.transAxes,
            ha="right", va="bottom", fontsize=10)
    return _save(fig, path)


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

    from cellmig.post.provenance import flatten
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


def _profile_curve(d):
    """(x, σ_xx) of a run's final profile: cell values where final_cells.npz has them."""
    fs = _final_cells(d)
    if fs is not None:
        return cell_profile(fs)
    prof = os.path.join(d, "profile.csv")
    if os.path.exists(prof):
        pr = _read(prof)
        if pr.get("x"):
            return pr["x"], pr["sigma_xx"]
    return None


def plot_compare(points: list[tuple[str, str]], path: str) -> str:
    """Runs overlaid: the extent and centroid over time, and the final σ_xx and p_x
    profiles, one colour per run, labelled. points: (label, run folder)."""
    fig, ((ext, cen), (sig, pol)) = _figure(2, 2, width=5.0, height=3.8)
    cents, sigs = [], []
    for label, d in points:
        h = _read(os.path.join(d, "history.csv")) if os.path.exists(os.path.join(d, "history.csv")) else {}
        if h.get("t"):
            t = [x / 3600.0 for x in h["t"]]
            ext.plot(t, [b - a for a, b in zip(h["x_min"], h["x_max"])], label=label)
            cen.plot(t, h["x_centroid"], label=label)
            cents += h["x_centroid"]
        curve = _profile_curve(d)
        if curve is not None:
            sig.plot(curve[0], curve[1], label=label)
            sigs += list(map(float, curve[1]))
        prof = os.path.join(d, "profile.csv")
        if os.path.exists(prof):
            pr = _read(prof)
            if pr.get("x"):
                pol.plot(pr["x"], pr["p_x"], label=label)
    clamp_span(cen, cents, MIN_SPAN["um"])
    clamp_span(sig, sigs, MIN_SPAN["kPa"])
    for ax, xl, yl, title in ((ext, "t [h]", "x_max − x_min [μm]", "extent"),
                              (cen, "t [h]", "centroid x [μm]", "net migration"),
                              (sig, "x [μm]", "σ_xx [kPa]", "final stress along the midline"),
                              (pol, "x [μm]", "p_x", "final polarisation")):
        _label(ax, xl, yl, title)
        if ax.get_lines():
            ax.legend(fontsize=7)
    return _save(fig, path)


def plot_sweep(sweep_dir: str, points: list[tuple[str, str]]) -> str | None:
    """Final σ_xx profiles of every completed point on one chart (the paper's Fig. 5),
    each labelled with its swept values. points: (label, run folder)."""
    curves = [(label, c) for label, c in ((label, _profile_curve(d)) for label, d in points) if c is not None]
    if not curves:
        return None
    fig, ((ax,),) = _figure(1, 1, width=6.0, height=4.2)
    for label, (x, s) in curves:
        ax.plot(x, s, label=label)
    _label(ax, "x [μm]", "σ_xx [kPa]", "final stress along the midline")
    ax.legend(fontsize=7)
    return _save(fig, os.path.join(sweep_dir, "profiles.png"))
