"""The report's figures (matplotlib, Agg backend, one PNG per figure).

`write_plots(data, out)` writes, from a `analysis.run_data.RunData`:

- `fig5a_position.png`   encoder x against camera x (truth dashed) per robot, and the
                         distance between encoder and camera position over time (Fig. 5(a))
- `fig5b_x_positions.png` x of every robot over time: encoder line, camera markers (Fig. 5(b))
- `fig5c_y_positions.png` y likewise (Fig. 5(c)); a panel per robot when their lines overlap
- `xy_paths.png`          the paths in the plane: encoder, camera, truth
- `spacing_errors.png`    each follower's spacing error, coordination start marked
- `torques.png`           applied wheel torques per robot against +-tau_limit, slip shaded
- `slip_speed.png`        slip speed of each wheel over time
- `mu_estimate.png`       the online friction estimate against mu_nominal and the true mu
                          under the wheels (only when the estimate moved off the nominal)
- `string_stability.png`  spacing error against robot index and its amplification from one
                          follower to the next (runs with more than three robots)
- `friction_map.png`      estimator.shared_map: where the robots measured mu, and the mu each
                          limit used against position beside the true one

Figures are built with `matplotlib.figure.Figure` directly (no pyplot state), so this is
safe to call from any thread and never opens a window.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from platoon_sim.analysis.run_data import RobotSeries, RunData

from platoon_sim.analysis import _plot_style as style
from platoon_sim.analysis._plot_style import overlapping  # noqa: F401 (part of this module's API)

# ---------------------------------------------------------------------------- figures

def fig5a_position(data: "RunData", out: Path) -> Path:
    ids = list(data.robots)
    per_robot = len(ids) <= 4
    rows = (len(ids) if per_robot else 1) + 1
    fig = style.figure(8.5, 2.3 * rows + 0.6)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for i, rid in enumerate(ids):
        s = data.robots[rid]
        ax = axes[i] if per_robot else axes[0]
        c = style.colour(i)
        d = style.dec(len(s.enc_t))
        ax.plot(s.enc_t[d], s.enc_x[d], color=c, linewidth=1.6, label="encoder")
        if len(s.cam_t):
            ax.plot(s.cam_t, s.cam_x, linestyle="none", marker="o", markersize=3.5, markerfacecolor="none",
                    color=c, markevery=style.marks(len(s.cam_t)), label="camera")
        d = style.dec(len(s.t))
        ax.plot(s.t[d], s.x[d], color="k" if per_robot else c, linestyle="--", linewidth=0.9, alpha=0.7,
                label="truth")
        if per_robot:
            ax.set_title(f"robot {rid}", fontsize=10, loc="left")
            ax.set_ylabel("x [m]")
            ax.legend(loc="upper left", fontsize=8)
            ax.grid(alpha=0.3)
    if not per_robot:
        axes[0].set_ylabel("x [m]")
        style.style_legend(axes[0], data, ["encoder", "camera", "truth"], loc="upper left", ncol=3)
        axes[0].grid(alpha=0.3)
    ax = axes[-1]
    for i, rid in enumerate(ids):
        tc, err = data.robots[rid].encoder_vs_camera()
        if len(err):
            ax.plot(tc, 1000 * err, color=style.colour(i), linewidth=1.4, label=f"robot {rid}")
    ax.set_ylabel("|encoder - camera| [mm]")
    style.plain_axis(ax, 1.0)
    ax.set_xlabel("time [s]")
    ax.set_title("distance between encoder odometry and camera position", fontsize=10, loc="left")
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(loc="upper left", fontsize=8, ncol=min(5, len(ids)))
    fig.suptitle(f"Fig. 5(a): position from encoders and camera - {style.subtitle(data)}")
    return style.save(fig, out, "fig5a_position.png")


def positions_figure(data: "RunData", coord: str, label: str):
    """Fig. 5(b)/(c): one coordinate of every robot over time, encoder line, camera circles,
    truth dashed. When two robots' lines would lie on top of each other (the y of a straight
    platoon: all zero), each robot gets its own panel (shared axes); with more than 4 robots
    they stay in one panel and each robot's line carries its own marker shape instead."""
    k, unit = style.y_scale(data, coord)
    min_span = 1.0 if unit == "mm" else 0.001  # 1 mm either way
    series = []
    for i, (rid, s) in enumerate(data.robots.items()):
        enc, cam, tru = (s.enc_x, s.cam_x, s.x) if coord == "x" else (s.enc_y, s.cam_y, s.y)
        series.append((i, rid, s, k * enc, k * cam, k * tru))
    values = [v for *_, e, c, t in series for v in (e, c, t) if len(v)]
    span = max(float(np.ptp(np.concatenate(values))) if values else 0.0, min_span)
    overlap = len(series) > 1 and style.overlapping([(s.enc_t, e) for _, _, s, e, _, _ in series], span)
    panels = overlap and len(series) <= 4
    fig = style.figure(8.5, 1.8 * len(series) + 1.2 if panels else 4.8)
    axes = list(fig.subplots(len(series), 1, sharex=True, sharey=True, squeeze=False)[:, 0]) if panels \
        else [fig.subplots()] * len(series)
    for ax, (i, rid, s, enc, cam, tru) in zip(axes, series):
        c = style.colour(i)
        d = style.dec(len(s.enc_t))
        marks = dict(marker=style.robot_marker(i), markersize=5, markevery=(i * 7, 7 * len(series))) \
            if overlap and not panels else {}
        ax.plot(s.enc_t[d], enc[d], color=c, linewidth=1.6, **marks)
        if len(s.cam_t):
            ax.plot(s.cam_t, cam, linestyle="none", marker="o", markersize=3.5, markerfacecolor="none",
                    color=c, markevery=style.marks(len(s.cam_t), 40))
        d = style.dec(len(s.t))
        ax.plot(s.t[d], tru[d], color=c, linestyle="--", linewidth=0.8, alpha=0.7)
        if panels:
            ax.set_title(f"robot {rid}", fontsize=10, loc="left")
    for ax in dict.fromkeys(axes):  # each distinct axes once
        style.coordination(ax, data, label=ax is axes[0])
        ax.set_ylabel(f"{coord} [{unit}]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    style.plain_axis(axes[0], min_span)  # shared y: once is enough
    extra = [h for h in axes[0].get_lines() if not h.get_label().startswith("_")]
    style.style_legend(axes[0], data, ["encoder", "camera", "truth"], extra, loc="best",
                  markers=overlap and not panels)
    title = f"{label}: {coord} positions of the robots - {style.subtitle(data)}"
    if panels:  # the legend under the panels, where it hides no point
        legend = axes[0].get_legend()
        handles, labels = legend.legend_handles, [t.get_text() for t in legend.get_texts()]
        legend.remove()
        fig.legend(handles, labels, fontsize=8, ncol=len(handles), loc="outside lower center")
        fig.suptitle(title + "\n(one panel per robot: their lines overlap)", fontsize=10)
    else:
        axes[0].set_title(title, fontsize=10)
    return fig


def _positions(data: "RunData", out: Path, coord: str, name: str, label: str) -> Path:
    return style.save(positions_figure(data, coord, label), out, name)


def xy_paths(data: "RunData", out: Path) -> Path:
    fig = style.figure(8.5, 4.8)
    ax = fig.subplots()
    for i, (rid, s) in enumerate(data.robots.items()):
        c = style.colour(i)
        d = style.dec(len(s.enc_t))
        ax.plot(s.enc_x[d], s.enc_y[d], color=c, linewidth=1.6)
        d = style.dec(len(s.t))
        ax.plot(s.x[d], s.y[d], color=c, linestyle="--", linewidth=0.9, alpha=0.7)
        if len(s.cam_t):
            ax.plot(s.cam_x, s.cam_y, linestyle="none", marker="o", markersize=3, markerfacecolor="none",
                    color=c, markevery=style.marks(len(s.cam_t), 40))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    style.plain_axis(ax, 0.001)
    ax.grid(alpha=0.3)
    style.style_legend(ax, data, ["encoder", "camera", "truth"], loc="best")
    ax.set_title(f"paths in the plane (axes not to scale) - {style.subtitle(data)}", fontsize=10)
    return style.save(fig, out, "xy_paths.png")


def spacing_errors(data: "RunData", out: Path) -> Path | None:
    followers = [(i, rid, s) for i, (rid, s) in enumerate(data.robots.items()) if len(s.spacing_t)]
    if not followers:
        return None
    fig = style.figure(8.5, 4.5)
    ax = fig.subplots()
    t0 = data.summary.coordination_start
    for i, rid, s in followers:
        d = style.dec(len(s.spacing_t))
        r = data.summary.robots[rid]
        rms = f", RMS {1000 * r.spacing_rms:.1f} mm after {t0:g} s" if r.spacing_n else ""
        ax.plot(s.spacing_t[d], 1000 * s.spacing_error[d], color=style.colour(i), linewidth=1.4,
                label=f"robot {rid} to robot {rid - 1}{rms}")
    ax.axhline(0, color="k", linewidth=0.7)
    if 0 < t0:
        ax.axvspan(min(float(s.spacing_t[0]) for _, _, s in followers), t0, color="0.85", alpha=0.5,
                   label="before coordination (own reference)")
    style.coordination(ax, data)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("spacing error [mm]")
    style.plain_axis(ax, 1.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    policy = f"({data.summary.spacing:g} m + {data.summary.headway:g} s x v)" if data.summary.headway \
        else f"{data.summary.spacing:g} m"
    ax.set_title(f"spacing error = gap along predecessor's heading - {policy} - "
                 f"{style.subtitle(data)}", fontsize=10)
    return style.save(fig, out, "spacing_errors.png")


def _shade_slip(ax, s: "RobotSeries") -> None:
    if not len(s.t) or not s.slipping.any():
        return
    ax.fill_between(s.t, 0, 1, where=s.slipping.any(axis=1), transform=ax.get_xaxis_transform(),
                    color="#d62728", alpha=0.12, linewidth=0, step="post", label="a wheel slipping")


def _figure_legend(fig, axes) -> None:
    """One legend under the subplots with every label any of them uses, once."""
    seen: dict[str, object] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    if seen:
        fig.legend(list(seen.values()), list(seen), fontsize=8, ncol=3, loc="outside lower center")


def torques(data: "RunData", out: Path) -> Path:
    ids = style.panel_ids(data)
    fig = style.figure(8.5, 2.2 * len(ids) + 0.7)
    axes = fig.subplots(len(ids), 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    limiter_on = (not data.scenario_stored) or data.scenario.limiter.enabled
    for k, (ax, rid) in enumerate(zip(axes, ids)):
        s = data.robots[rid]
        d = style.dec(len(s.t))
        ax.plot(s.t[d], s.tau[d, 0], color="#1f77b4", linewidth=2.0, label="right wheel, applied")
        ax.plot(s.t[d], s.tau[d, 1], color="#ff7f0e", linewidth=1.0, label="left wheel, applied")
        if len(s.status_t):
            d2 = style.dec(len(s.status_t))
            ax.plot(s.status_t[d2], s.tau_raw[d2, 0], color="#1f77b4", linewidth=0.7, alpha=0.45,
                    linestyle="-.", label="right, before the limiter")
            ax.plot(s.status_t[d2], s.tau_raw[d2, 1], color="#ff7f0e", linewidth=0.7, alpha=0.45,
                    linestyle="-.", label="left, before the limiter")
            lim_label = "+-tau_limit" if limiter_on else "+-tau_limit (limiter off: not applied)"
            ax.plot(s.status_t[d2], s.tau_limit[d2], color="k", linestyle="--", linewidth=1.0,
                    label=lim_label)
            ax.plot(s.status_t[d2], -s.tau_limit[d2], color="k", linestyle="--", linewidth=1.0)
        _shade_slip(ax, s)
        ax.axhline(0, color="0.6", linewidth=0.5)
        ax.set_ylabel("torque [N m]")
        ax.set_title(f"robot {rid}", fontsize=10, loc="left")
        ax.grid(alpha=0.3)
    _figure_legend(fig, axes)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"wheel torques against the slip limit - {style.subtitle(data)}{style.panels_note(data)}")
    return style.save(fig, out, "torques.png")


def slip_speed(data: "RunData", out: Path) -> Path:
    ids = style.panel_ids(data)
    fig = style.figure(8.5, 1.9 * len(ids) + 0.7)
    axes = fig.subplots(len(ids), 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    for k, (ax, rid) in enumerate(zip(axes, ids)):
        s = data.robots[rid]
        d = style.dec(len(s.t))
        ax.plot(s.t[d], s.slip_speed[d, 0], color="#1f77b4", linewidth=2.0, label="right wheel")
        ax.plot(s.t[d], s.slip_speed[d, 1], color="#ff7f0e", linewidth=1.0, label="left wheel")
        _shade_slip(ax, s)
        r = data.summary.robots.get(rid)
        extra = f": slipping {r.slip_time:.2f} s, max {r.max_slip_speed:.3f} m/s" if r else ""
        ax.set_title(f"robot {rid}{extra}", fontsize=10, loc="left")
        ax.set_ylabel("slip speed [m/s]")
        ax.grid(alpha=0.3)
    top = max((float(np.nanmax(data.robots[rid].slip_speed)) for rid in ids if len(data.robots[rid].t)),
              default=0.0)
    axes[0].set_ylim(0, max(1.1 * top, 0.005))  # shared; numerical noise (1e-16 m/s) reads as zero
    _figure_legend(fig, axes)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"wheel slip speed (contact velocity relative to the floor) - {style.subtitle(data)}"
                 f"{style.panels_note(data)}")
    return style.save(fig, out, "slip_speed.png")


def mu_moved(data: "RunData", tol: float = 1e-6) -> bool:
    nominal = data.scenario.limiter.mu_nominal
    return any(len(s.mu_estimate) and np.nanmax(np.abs(s.mu_estimate - nominal)) > tol
               for s in data.robots.values())


def mu_estimate(data: "RunData", out: Path) -> Path | None:
    if not mu_moved(data):
        return None
    fig = style.figure(8.5, 4.5)
    ax = fig.subplots()
    for i, (rid, s) in enumerate(data.robots.items()):
        c = style.colour(i)
        if len(s.status_t):
            d = style.dec(len(s.status_t))
            ax.plot(s.status_t[d], s.mu_estimate[d], color=c, linewidth=1.6, label=f"robot {rid} estimate")
        if len(s.t) and np.nanmax(s.mu_true) > 0:
            d = style.dec(len(s.t))
            true = np.min(s.mu_true[d], axis=1)
            true = np.where(true > 0, true, np.nan)  # 0 = not computed yet (before the first step)
            ax.plot(s.t[d], true, color=c, linewidth=0.8, linestyle=":",
                    label=f"robot {rid} true mu (lower wheel)")
    nominal = data.scenario.limiter.mu_nominal
    ax.axhline(nominal, color="k", linestyle="--", linewidth=1.0, label=f"mu_nominal = {nominal:g}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("friction coefficient mu [-]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2, loc="best")
    ax.set_title(f"online friction estimate - {style.subtitle(data)}", fontsize=10)
    return style.save(fig, out, "mu_estimate.png")


# ---------------------------------------------------------------------------- string stability

def string_stability_plot(data: "RunData", out: Path) -> Path | None:
    """`string_stability.png`: max and RMS spacing error against robot index, and the
    amplification from each follower to the next (runs with more than three robots)."""
    from platoon_sim.analysis.stability import STRING_TOLERANCE, string_stability

    ss = string_stability(data.summary)
    if ss is None:
        return None
    fig = style.figure(8.5, 6.0)
    ax, ax2 = fig.subplots(2, 1, sharex=True)
    ids = np.array(ss.ids)
    ax.plot(ids, 1000 * np.array(ss.max_error), "o-", color=style.colour(1), label="max |error|")
    ax.plot(ids, 1000 * np.array(ss.rms_error), "s-", color=style.colour(0), label="RMS")
    ax.set_ylabel("spacing error [mm]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"spacing error along the string ({data.scenario.robots.topology}) - {style.subtitle(data)}",
                 fontsize=10)
    ax2.plot(ids[1:], ss.amp_max, "o-", color=style.colour(1), label="max, robot i / robot i-1")
    ax2.plot(ids[1:], ss.amp_rms, "s-", color=style.colour(0), label="RMS, robot i / robot i-1")
    ax2.axhline(1.0, color="k", linewidth=1.0, linestyle="--", label="1: no growth")
    ax2.axhspan(1.0, STRING_TOLERANCE, color="0.85", alpha=0.5)
    ax2.set_xlabel("robot (string order)")
    ax2.set_ylabel("amplification [-]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    ax2.set_xticks(ids if len(ids) <= 15 else ids[::max(1, len(ids) // 15)])
    return style.save(fig, out, "string_stability.png")


# ---------------------------------------------------------------------------- shared friction map

def friction_map(data: "RunData", out: Path) -> Path | None:
    """`friction_map.png` (runs with estimator.shared_map): where the robots measured mu and
    what, over their paths and the floor's patches; below, the mu each robot's limit used
    against its position, beside the true mu under its wheels."""
    if not data.friction:
        return None
    fig = style.figure(9.0, 7.5)
    ax, ax2 = fig.subplots(2, 1, height_ratios=[1.2, 1.0])
    _map_plane(fig, ax, ax2, data)
    nominal = data.scenario.limiter.mu_nominal
    for i, (rid, s) in enumerate(data.robots.items()):
        if len(s.status_t) and len(s.t):
            xr = np.interp(s.status_t, s.t, s.x)
            d = style.dec(len(xr))
            ax2.plot(xr[d], s.mu_estimate[d], color=style.colour(i), linewidth=1.6,
                     label=f"robot {rid}: mu of its limit")
            true = np.min(s.mu_true, axis=1)
            ok = true > 0
            d = style.dec(int(ok.sum()))
            ax2.plot(s.x[ok][d], true[ok][d], color=style.colour(i), linewidth=0.8, linestyle=":")
    ax2.axhline(nominal, color="k", linestyle="--", linewidth=1.0, label=f"mu_nominal = {nominal:g}")
    if any(len(s.x) for s in data.robots.values()):
        ax2.set_xlim(ax.get_xlim())
    ax2.set_xlabel("x of the robot [m]")
    ax2.set_ylabel("mu [-]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8, loc="best")
    ax2.set_title("the limit's mu against position (solid) and the true mu under the wheels (dotted)",
                  fontsize=10)
    return style.save(fig, out, "friction_map.png")


def _map_plane(fig, ax, ax2, data: "RunData") -> None:
    """The upper panel of the friction map: patches, paths and each measurement, coloured by mu
    (the patches are shaded on the lower panel too)."""
    from matplotlib.patches import Rectangle

    nominal = data.scenario.limiter.mu_nominal
    ys = [s.y for s in data.robots.values() if len(s.y)]
    lo_y = min(float(np.min(y)) for y in ys) - 0.3 if ys else -1.0
    hi_y = max(float(np.max(y)) for y in ys) + 0.3 if ys else 1.0
    for patch in data.scenario.surface.patches:
        y0, y1 = max(patch.y_min, lo_y), min(patch.y_max, hi_y)
        ax.add_patch(Rectangle((patch.x_min, y0), patch.x_max - patch.x_min, y1 - y0, color="0.85",
                               zorder=0, label=f"patch, true mu {patch.mu_s:g}"))
        ax2.axvspan(patch.x_min, patch.x_max, color="0.85", zorder=0)
    for i, s in enumerate(data.robots.values()):
        if len(s.x):
            d = style.dec(len(s.x))
            ax.plot(s.x[d], s.y[d], color=style.colour(i), linewidth=0.8, alpha=0.6)
    obs = data.friction
    markers = "osd^v<>p*h"
    sc = None
    for j, rid in enumerate(sorted({o.robot for o in obs})):
        mine = [o for o in obs if o.robot == rid]
        sc = ax.scatter([o.x for o in mine], [o.y for o in mine], c=[o.mu for o in mine], cmap="viridis",
                        vmin=0.0, vmax=nominal, marker=markers[j % len(markers)], s=36, edgecolors="k",
                        linewidths=0.4, label=f"measured by robot {rid}", zorder=3)
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="measured mu")
    ax.set_ylim(lo_y, hi_y)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"shared friction map: {len(obs)} measurements, radius {data.scenario.estimator.map_radius:g} m "
                 f"- {style.subtitle(data)}", fontsize=10)


def write_plots(data: "RunData", out: str | Path) -> list[Path]:
    """Write every figure into `out` (created); returns the paths written, in order."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        fig5a_position(data, out),
        _positions(data, out, "x", "fig5b_x_positions.png", "Fig. 5(b)"),
        _positions(data, out, "y", "fig5c_y_positions.png", "Fig. 5(c)"),
        xy_paths(data, out),
        spacing_errors(data, out),
        torques(data, out),
        slip_speed(data, out),
        mu_estimate(data, out),
        string_stability_plot(data, out),
        friction_map(data, out),
    ]
    return [p for p in written if p is not None]
