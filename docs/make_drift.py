"""The drift fit of docs/results.md ("The paper's drift, explained"), with its scatter.

In-process runs of `paper-platoon-unlimited` over tyre grip spreads and seeds, with the
bundled floor texture and without it. Per robot: the grip difference of its tyres
Δg = g_R − g_L, how long it slid, and its sideways drift (true final y). Fits drift = k Δg
and drift = c Δg T_slide, prints the figures as one JSON line and draws
docs/results/drift/drift_fit.png (drift against Δg, the residuals against Δg).
Rerun:  .venv/bin/python docs/make_drift.py   (~40 s)
"""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "drift" / "drift_fit.png"
SPREADS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)
SEEDS = range(1, 7)


def robots(texture: bool) -> np.ndarray:
    """Rows (Δg, slide time [s], drift [m]) of every robot of the sweep."""
    rows = []
    for spread in SPREADS:
        for seed in SEEDS:
            sets = [f"surface.wheel_grip_spread={spread}"] + ([] if texture else ["surface.variation=0"])
            res = run_inprocess(load_scenario("paper-platoon-unlimited", sets, seed=seed))
            for i, (g_r, g_l) in enumerate(res.world._grip):
                rows.append((g_r - g_l, res.summary.robots[i + 1].slip_time, res.trace["truth_pose"][-1, i, 1]))
    return np.array(rows)


def fit(data: np.ndarray) -> dict:
    """Least squares through the origin of drift on Δg and on Δg × slide time."""
    dg, slide, y = data.T
    k = float(dg @ y / (dg @ dg))
    x = dg * slide
    c = float(x @ y / (x @ x))
    rms = lambda r: float(np.sqrt(np.mean(r ** 2)))  # noqa: E731
    big = np.abs(dg) > 0.03
    ratio = y[big] / dg[big]
    flat = np.abs(dg) < 1e-12
    return {"robots": len(y), "k": round(k, 3), "corr_k": round(float(np.corrcoef(dg, y)[0, 1]), 3),
            "resid_rms_k": round(rms(y - k * dg), 4), "resid_max_k": round(float(np.abs(y - k * dg).max()), 4),
            "c": round(c, 3), "corr_c": round(float(np.corrcoef(x, y)[0, 1]), 3), "resid_rms_c": round(rms(y - c * x), 4),
            "ratio_p10_p50_p90": [round(float(v), 2) for v in np.percentile(ratio, [10, 50, 90])],
            "ratio_min_max": [round(float(ratio.min()), 2), round(float(ratio.max()), 2)],
            "drift_at_dg0_max": round(float(np.abs(y[flat]).max()), 4) if flat.any() else None,
            "drift_at_dg0_rms": round(rms(y[flat]), 4) if flat.any() else None}


def plot(textured: np.ndarray, smooth: np.ndarray, k: float) -> None:
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 7), sharex=True, height_ratios=(2, 1))
    for data, marker, label in ((textured, "o", "bundled floor texture"), (smooth, "x", "no texture")):
        dg, slide, y = data.T
        sc = top.scatter(dg, 100 * y, c=slide, cmap="viridis", marker=marker, s=22, label=label, vmin=0, vmax=1.2)
        bottom.scatter(dg, 100 * (y - k * dg), c=slide, cmap="viridis", marker=marker, s=22, vmin=0, vmax=1.2)
    line = np.linspace(-0.5, 0.5, 3)
    top.plot(line, 100 * k * line, "k--", lw=1, label=f"fit: drift = {k:.2f} m × Δg")
    top.set_ylabel("drift (true final y) [cm]")
    top.legend(loc="upper left")
    bottom.axhline(0, color="k", lw=0.8)
    bottom.set_ylabel("residual [cm]")
    bottom.set_xlabel("grip difference of the tyres Δg = g_R − g_L")
    fig.colorbar(sc, ax=(top, bottom), label="slide time of the robot [s]")
    top.set_title("paper-platoon-unlimited, 6 grip spreads × 6 seeds × 3 robots")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110)
    plt.close(fig)


def main() -> None:
    textured, smooth = robots(texture=True), robots(texture=False)
    a, b = fit(textured), fit(smooth)
    plot(textured, smooth, a["k"])
    print(json.dumps({"texture": a, "no_texture": b, "plot": str(OUT)}))


if __name__ == "__main__":
    main()
