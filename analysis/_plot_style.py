"""What every figure of the report shares: a Figure without pyplot, colours and markers per
robot, decimation of long series, legends, axes in plain units, titles and saving."""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from platoon_sim.analysis.run_data import RunData



MAX_POINTS = 4000  # per line; longer series are decimated by a stride
MAX_PANELS = 8  # robots shown in per-robot subplots
DPI = 110


def figure(width: float, height: float):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def colour(i: int) -> str:
    palette = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
               "#bcbd22", "#17becf"]
    return palette[i % len(palette)]


def dec(n: int, max_points: int = MAX_POINTS) -> slice:
    return slice(None, None, max(1, int(np.ceil(n / max_points))))


def marks(n: int, per_line: int = 60) -> int:
    """markevery giving about `per_line` markers on a line of n points."""
    return max(1, n // per_line)


def style_legend(ax, data: "RunData", styles: list[str], extra: list | None = None, markers: bool = False,
                  **kw) -> None:
    """One legend entry per robot colour (with its marker shape when `markers`) plus one per
    line style (encoder / camera / truth)."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=colour(i), linewidth=2.5, label=f"robot {rid}",
                      marker=robot_marker(i) if markers else None, markersize=5)
               for i, rid in enumerate(data.robots)][:12]
    looks = {"encoder": dict(color="0.2", linewidth=1.6),
             "camera": dict(color="0.2", linestyle="none", marker="o", markersize=4, markerfacecolor="none"),
             "truth": dict(color="0.2", linestyle="--", linewidth=0.9)}
    handles += [Line2D([], [], label=name, **looks[name]) for name in styles]
    handles += extra or []
    if len(data.robots) > 4:  # many entries: beside the axes, not over the lines
        kw.update(loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=1)
    ax.legend(handles=handles, fontsize=8, ncol=kw.pop("ncol", 2), **kw)


def plain_axis(ax, min_span: float) -> None:
    """Tick labels as plain numbers, never an offset or a power (`1e-12` over a mm axis reads
    as a real value), and at least `min_span` of range, so numerical noise (1e-12 mm) reads
    as flat zero instead of being blown up to fill the axes. Call after plotting."""
    from matplotlib.ticker import ScalarFormatter

    fmt = ScalarFormatter(useOffset=False)
    fmt.set_scientific(False)
    ax.yaxis.set_major_formatter(fmt)
    lo, hi = ax.get_ylim()
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * min_span, mid + 0.5 * min_span)


def robot_marker(i: int) -> str:
    """A marker shape per robot (not the camera's circle), to tell overlapping lines apart."""
    return ["s", "^", "D", "v", "P", "X", "*", "<", ">", "h"][i % 10]


def overlapping(curves: list[tuple[np.ndarray, np.ndarray]], span: float, tol: float = 0.02,
                share: float = 0.5) -> bool:
    """True when some two of the (t, value) curves lie within `tol` x `span` of each other for
    more than `share` of their common time: drawn in one panel, one would hide the other."""
    for a in range(len(curves)):
        for b in range(a + 1, len(curves)):
            (ta, va), (tb, vb) = curves[a], curves[b]
            if len(ta) < 2 or len(tb) < 2:
                continue
            lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
            if hi <= lo:
                continue
            grid = np.linspace(lo, hi, 400)
            close = np.abs(np.interp(grid, ta, va) - np.interp(grid, tb, vb)) <= tol * span
            if close.mean() > share:
                return True
    return False


def y_scale(data: "RunData", coord: str) -> tuple[float, str]:
    """(factor, unit) for a position axis: mm when every value stays within 0.1 m."""
    if coord != "y":
        return 1.0, "m"
    vals = [np.abs(a).max() for s in data.robots.values() for a in (s.enc_y, s.cam_y, s.y) if len(a)]
    return (1000.0, "mm") if vals and max(vals) < 0.1 else (1.0, "m")


def coordination(ax, data: "RunData", label: bool = True) -> None:
    t0 = data.summary.coordination_start
    if data.summary.n > 1 and 0 < t0 <= data.summary.last_t:
        ax.axvline(t0, color="0.4", linestyle=":", linewidth=1.2,
                   label=f"coordination starts ({t0:g} s)" if label else None)


def subtitle(data: "RunData") -> str:
    return f"{data.name} ({data.limiter_label})"


def save(fig, out: Path, name: str) -> Path:
    path = out / name
    fig.savefig(path)
    return path


def panel_ids(data: "RunData") -> list[int]:
    """Robots given a subplot: all of them, or the MAX_PANELS that slipped / saturated most."""
    ids = list(data.robots)
    if len(ids) <= MAX_PANELS:
        return ids
    res = data.summary.robots

    def score(rid: int):
        r = res.get(rid)
        return (r.slip_time, r.saturated_fraction, r.max_slip_speed, -rid) if r else (0, 0, 0, -rid)

    return sorted(sorted(ids, key=score, reverse=True)[:MAX_PANELS])


def panels_note(data: "RunData") -> str:
    n = len(data.robots)
    return f" - {MAX_PANELS} of {n} robots, those that slipped or saturated most" if n > MAX_PANELS else ""
