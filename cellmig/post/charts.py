"""Line charts to PNG with Pillow alone: the run's expansion.png and profile.png.

Why not matplotlib for these two: importing it and drawing the two figures would be the
largest part of a default `cellmig run`. Pillow (a dependency of matplotlib, so present
wherever matplotlib is) imports and draws both in a small part of that (docs/solvers.md,
"Numbers behind the code"). matplotlib stays for what needs it: the 2D monolayer map and
the comparison and sweep figures.

What a panel has: a frame, "nice" ticks (1, 2, 2.5, 5 × 10ⁿ) with labels, axis labels, a
title, lines (optionally with dot markers), a legend. Drawn at SUPERSAMPLE × the size and
reduced (a box filter), which antialiases the lines; text is antialiased by FreeType.
A y-range narrower than `min_span` is widened to it around the data: round-off (±3e-14 μm of a
centroid that does not move) is drawn as the flat line it is.
"""
from __future__ import annotations

import math
import os

SUPERSAMPLE = 2
DPI = 100                          # pixels per inch of the figure sizes below (as matplotlib's)
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd")
MARGINS = (0.80, 0.25, 0.45, 0.55)  # inches: left, right, top, bottom of each panel


def font_file() -> str | None:
    """DejaVu Sans: matplotlib's own copy (found without importing matplotlib), else the system's."""
    import importlib.util
    spec = importlib.util.find_spec("matplotlib")
    candidates = [os.path.join(p, "mpl-data", "fonts", "ttf", "DejaVuSans.ttf")
                  for p in (spec.submodule_search_locations or [])] if spec else []
    candidates.append("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")
    return next((c for c in candidates if os.path.exists(c)), None)


_FONTS: dict = {}


def _font(size_pt: float):
    from PIL import ImageFont
    px = int(round(size_pt * DPI / 72.0 * SUPERSAMPLE))
    if px not in _FONTS:
        path = font_file()
        _FONTS[px] = ImageFont.truetype(path, px) if path else ImageFont.load_default()
    return _FONTS[px]


def nice_ticks(lo: float, hi: float, target: int = 5) -> list[float]:
    """Ticks at multiples of 1, 2, 2.5 or 5 × 10ⁿ inside [lo, hi], about `target` of them."""
    span = hi - lo
    if not (math.isfinite(span) and span > 0):
        return [lo]
    raw = span / target
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw * 0.999)
    first = math.ceil(lo / step - 1e-9)
    last = math.floor(hi / step + 1e-9)
    return [k * step for k in range(first, last + 1)]


def tick_labels(ticks: list[float]) -> list[str]:
    """The fewest decimals that tell the ticks apart; ×10ⁿ notation for very large or small."""
    if len(ticks) < 2:
        return [f"{t:g}" for t in ticks]
    step = abs(ticks[1] - ticks[0])
    top = max(abs(t) for t in ticks)
    if top >= 1e5 or top < 1e-3:
        # ×10ⁿ notation with the fewest mantissa digits whose labels read back as their ticks
        digits = 0
        while digits < 12 and any(abs(float(f"{t:.{digits}e}") - t) > 1e-6 * step for t in ticks):
            digits += 1
        return [f"{t:.{digits}e}".replace("-", "−") for t in ticks]
    dec = 0
    while dec < 8 and any(abs(round(t, dec) - t) > 1e-6 * step for t in ticks):
        dec += 1
    return [f"{0.0 if abs(t) < 1e-9 * step else t:.{dec}f}".replace("-", "−") for t in ticks]


def limits(values, min_span: float, margin: float = 0.05) -> tuple[float, float]:
    """(lo, hi) of the finite values with a margin; at least min_span wide around them."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return 0.0, 1.0
    lo, hi = min(vals), max(vals)
    if hi - lo < min_span or hi == lo:
        mid = 0.5 * (lo + hi)
        width = min_span if min_span > 0 else (0.1 * abs(mid) or 1.0)     # one value: a span around it
        width = max(width, 64 * math.ulp(mid))                            # representable at that magnitude
        return mid - 0.5 * width, mid + 0.5 * width
    pad = margin * (hi - lo)
    return lo - pad, hi + pad


class Panel:
    """One set of axes: lines in data coordinates and their labels."""

    def __init__(self, title: str, xlabel: str, ylabel: str, min_span_y: float = 0.0):
        self.title, self.xlabel, self.ylabel = title, xlabel, ylabel
        self.min_span_y = float(min_span_y)
        self.lines: list[dict] = []

    def line(self, x, y, label: str | None = None, marker: bool = False, width: float = 1.5):
        self.lines.append({"x": [float(v) for v in x], "y": [float(v) for v in y], "label": label,
                           "marker": marker, "width": width, "colour": COLOURS[len(self.lines) % len(COLOURS)]})

    def xlim(self):
        return limits([v for ln in self.lines for v in ln["x"]], 0.0, margin=0.05)

    def ylim(self):
        return limits([v for ln in self.lines for v in ln["y"]], self.min_span_y)


def _segments(x, y):
    """Runs of consecutive finite points (a NaN breaks the line)."""
    run: list = []
    for a, b in zip(x, y):
        if math.isfinite(a) and math.isfinite(b):
            run.append((a, b))
        elif run:
            yield run
            run = []
    if run:
        yield run


def _text_size(draw, text, font):
    l, t, r, b = draw.textbbox((0, 0), text, font=font)
    return r - l, b - t


def _legend_corner(panel: Panel, px, box, bw, bh, pad):
    """The top-left pixel of the legend: the corner of the plotting area whose box covers
    the least of the lines (points along them every few pixels; upper left on a tie), as
    matplotlib's `loc="best"`."""
    x0, y0, x1, y1 = box
    corners = [(x0 + pad, y0 + pad), (x1 - pad - bw, y0 + pad), (x0 + pad, y1 - pad - bh), (x1 - pad - bw, y1 - pad - bh)]
    pts = []
    for ln in panel.lines:
        for run in _segments(ln["x"], ln["y"]):
            q = [px(a, b) for a, b in run]
            pts += q[:1]
            for (ua, va), (ub, vb) in zip(q, q[1:]):
                n = min(50, int(math.hypot(ub - ua, vb - va) / (4 * SUPERSAMPLE)) + 1)
                pts += [(ua + (ub - ua) * k / n, va + (vb - va) * k / n) for k in range(1, n + 1)]

    def covered(c):
        return sum(1 for u, v in pts if c[0] <= u <= c[0] + bw and c[1] <= v <= c[1] + bh)
    return min(corners, key=covered)


def _draw_panel(img, draw, panel: Panel, box):
    """Draw a panel into the pixel box (x0, y0, x1, y1) of its plotting area."""
    from PIL import Image, ImageDraw
    S = SUPERSAMPLE
    x0, y0, x1, y1 = box
    (xa, xb), (ya, yb) = panel.xlim(), panel.ylim()
    sx = (x1 - x0) / (xb - xa)
    sy = (y1 - y0) / (yb - ya)

    def px(x, y):
        return (x0 + (x - xa) * sx, y1 - (y - ya) * sy)
    tick_font, label_font, title_font, legend_font = _font(9), _font(10), _font(10), _font(8)
    black = (0, 0, 0)
    # the lines, clipped to the plotting area: drawn on a layer the size of the area
    layer = Image.new("RGBA", (x1 - x0, y1 - y0), (255, 255, 255, 0))
    ld = ImageDraw.Draw(layer)
    for ln in panel.lines:
        w = max(1, int(round(ln["width"] * S * DPI / 72.0)))
        for run in _segments(ln["x"], ln["y"]):
            pts = [(u - x0, v - y0) for u, v in (px(a, b) for a, b in run)]
            if len(pts) > 1:
                ld.line(pts, fill=ln["colour"], width=w, joint="curve")
            if ln["marker"] or len(pts) == 1:
                r = 1.6 * S * DPI / 72.0
                for u, v in pts:
                    ld.ellipse((u - r, v - r, u + r, v + r), fill=ln["colour"])
    img.paste(layer, (x0, y0), layer)
    draw.rectangle((x0, y0, x1, y1), outline=black, width=max(1, S))
    tl = 3.5 * S * DPI / 72.0
    xt, yt = nice_ticks(xa, xb), nice_ticks(ya, yb)
    for t, s in zip(xt, tick_labels(xt)):
        u = px(t, ya)[0]
        draw.line((u, y1, u, y1 + tl), fill=black, width=S)
        w, h = _text_size(draw, s, tick_font)
        draw.text((u - w / 2, y1 + tl + 2 * S), s, font=tick_font, fill=black)
    widest = 0
    for t, s in zip(yt, tick_labels(yt)):
        v = px(xa, t)[1]
        draw.line((x0 - tl, v, x0, v), fill=black, width=S)
        w, h = _text_size(draw, s, tick_font)
        widest = max(widest, w)
        draw.text((x0 - tl - 3 * S - w, v - h / 2 - 2 * S), s, font=tick_font, fill=black, anchor="la")
    w, h = _text_size(draw, panel.xlabel, label_font)
    draw.text(((x0 + x1) / 2 - w / 2, y1 + tl + 6 * S + h), panel.xlabel, font=label_font, fill=black)
    # the y label, rotated: drawn on its own image
    w, h = _text_size(draw, panel.ylabel, label_font)
    lab = Image.new("RGBA", (w + 4 * S, h + 6 * S), (255, 255, 255, 0))
    ImageDraw.Draw(lab).text((2 * S, 0), panel.ylabel, font=label_font, fill=black)
    lab = lab.rotate(90, expand=True)
    img.paste(lab, (int(x0 - tl - 6 * S - widest - lab.width), int((y0 + y1) / 2 - lab.height / 2)), lab)
    w, h = _text_size(draw, panel.title, title_font)
    draw.text(((x0 + x1) / 2 - w / 2, y0 - h - 8 * S), panel.title, font=title_font, fill=black)
    labelled = [ln for ln in panel.lines if ln["label"]]
    if labelled:
        rows = [(ln, _text_size(draw, ln["label"], legend_font)) for ln in labelled]
        lh = max(h for _, (_, h) in rows) + 5 * S
        key = 22 * S
        bw = key + max(w for _, (w, _) in rows) + 14 * S
        bh = lh * len(rows) + 6 * S
        lx, ly = _legend_corner(panel, px, box, bw, bh, 8 * S)
        draw.rectangle((lx, ly, lx + bw, ly + bh), fill=(255, 255, 255), outline=(204, 204, 204), width=S)
        for k, (ln, _) in enumerate(rows):
            cy = ly + 4 * S + lh * k + lh / 2
            draw.line((lx + 5 * S, cy, lx + 5 * S + key - 6 * S, cy), fill=ln["colour"], width=2 * S)
            if ln["marker"]:
                r = 1.6 * S * DPI / 72.0
                c = lx + 5 * S + (key - 6 * S) / 2
                draw.ellipse((c - r, cy - r, c + r, cy + r), fill=ln["colour"])
            draw.text((lx + key + 4 * S, cy - lh / 2 + 1 * S), ln["label"], font=legend_font, fill=black)


def render(panels: list[Panel], path: str, width_in: float = 4.6, height_in: float = 3.6) -> str:
    """The panels side by side, each width_in × height_in inches at DPI, as a PNG (written
    beside and renamed, so that a reader never sees half a file)."""
    from PIL import Image, ImageDraw
    S = SUPERSAMPLE
    pw, ph = int(round(width_in * DPI)) * S, int(round(height_in * DPI)) * S
    img = Image.new("RGB", (pw * len(panels), ph), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    left, right, top, bottom = (int(round(m * DPI * S)) for m in MARGINS)
    for k, panel in enumerate(panels):
        _draw_panel(img, draw, panel, (k * pw + left, top, (k + 1) * pw - right, ph - bottom))
    out = img.reduce(S) if S > 1 else img
    tmp = path + ".tmp.png"
    with open(tmp, "wb") as fh:
        fh.write(png_bytes(out.tobytes(), out.width, out.height))
    os.replace(tmp, path)
    return path


def png_bytes(rgb: bytes, width: int, height: int, level: int = 1) -> bytes:
    """An 8-bit RGB PNG of the raw rows (no filter, zlib `level`). Written here rather than by
    Image.save, which first imports Pillow's BMP, GIF, JPEG and PPM plugins (a cost at every run)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    row = 3 * width
    raw = b"".join(b"\x00" + rgb[k * row:(k + 1) * row] for k in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, level)) + chunk(b"IEND", b""))
