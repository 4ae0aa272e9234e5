"""The generated tables of docs/results.md: which runs feed each, how each renders, and the
markers that hold them in the document.

A block is the text between `<!-- results:NAME -->` and `<!-- /results:NAME -->`. Each
block here names the runs it needs (scenario, `--set`s, seed) and renders their per-robot
rows (`RunSummary.rows()`, or the `robots` of `platoon run --json`) as markdown, so the
document's figures can be regenerated and compared with a fresh run
(docs/make_results.py; tests/science/test_results_doc.py). Running is the caller's job.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Callable

from platoon_sim.analysis.stability import StringStability, stability_of

Rows = list[dict]  # one dict per robot, the keys of RunSummary.rows()
MARK = re.compile(r"<!-- results:(?P<name>[\w-]+) -->\n(?P<body>.*?)<!-- /results:(?P=name) -->", re.S)


@dataclass(frozen=True)
class RunKey:
    """One run a block needs."""

    scenario: str
    sets: tuple[str, ...] = ()
    seed: int = 1


@dataclass(frozen=True)
class Block:
    """A generated table: its runs, its renderer (rows of each run, in order -> markdown), and
    whether the reference is the distributed run (False: an in-process sweep, as documented)."""

    runs: tuple[RunKey, ...]
    render: Callable[[list[Rows]], str] = field(compare=False)
    distributed: bool = True


def normalise(rows: Rows) -> Rows:
    """JSON's null back to nan, so distributed and in-process rows render alike."""
    return [{k: (math.nan if v is None else v) for k, v in r.items()} for r in rows]


# ---------------------------------------------------------------- the markers


def blocks(text: str) -> dict[str, str]:
    """Every generated block of a document, by name."""
    return {m["name"]: m["body"] for m in MARK.finditer(text)}


def replace(text: str, fresh: dict[str, str]) -> str:
    """The document with the named blocks' bodies replaced (each name must be in it)."""
    missing = sorted(set(fresh) - set(blocks(text)))
    if missing:
        raise KeyError(f"no block marked {', '.join(missing)} in the document")

    def sub(m: re.Match) -> str:
        body = fresh.get(m["name"], m["body"])
        return f"<!-- results:{m['name']} -->\n{body}<!-- /results:{m['name']} -->"

    return MARK.sub(sub, text)


def differing(text: str, fresh: dict[str, str]) -> list[str]:
    """Names of the blocks whose body in the document is not the fresh one (or is missing)."""
    have = blocks(text)
    return [name for name, body in fresh.items() if have.get(name) != body]


# ---------------------------------------------------------------- formatting


def _f(v: float, nd: int = 3) -> str:
    """v to nd decimals, nan as "-", and no "-0.000"."""
    return "-" if v is None or math.isnan(v) else f"{(round(v, nd) or 0.0):.{nd}f}"


def _per_robot(rows: Rows, key: str, nd: int = 2, scale: float = 1.0, followers: bool = False) -> str:
    vals = [r[key] * scale for r in rows if not (followers and r["id"] == 1)]
    return " / ".join(_f(v, nd) for v in vals)


def _span(vals: list[float], nd: int, unit: str = "") -> str:
    vals = [v for v in vals if not math.isnan(v)]
    if not vals:
        return "-"
    if not any(vals):
        return "0"
    lo, hi = min(vals), max(vals)
    return f"{_f(lo, nd)}{unit}" if round(lo, nd) == round(hi, nd) else f"{_f(lo, nd)} to {_f(hi, nd)}{unit}"


def _mm(v: float) -> str:
    return "-" if math.isnan(v) else ("< 0.1 mm" if v < 5e-5 else f"{1000 * v:.1f} mm")


def _table(head: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in body]) + "\n"


def _when(rows: Rows) -> str:
    return _f(max(r["positions_t"] for r in rows), 2)


def _worst(rows: Rows, key: str, followers: bool = False) -> float:
    vals = [r[key] for r in rows if not (followers and r["id"] == 1) and not math.isnan(r[key])]
    return max(vals) if vals else math.nan


def _slipping(rows: Rows) -> str:
    return "0" if not any(r["slip_time"] for r in rows) else _per_robot(rows, "slip_time") + " s"


# ---------------------------------------------------------------- the tables


def single(runs: list[Rows]) -> str:
    """Fig. 5(a): limit on and off, the one robot's final positions."""
    body = []
    for label, rows in zip(("limit on (`paper-single`)", "limit off (`paper-single-unlimited`)"), runs):
        r = rows[0]
        slip = "never" if not r["slip_time"] else f"{r['slip_time']:.2f} s, up to {r['max_slip_speed']:.2f} m/s"
        body.append([label, f"{_f(r['encoder_x'])}, {_f(r['encoder_y'])}", f"{_f(r['camera_x'])}, {_f(r['camera_y'])}",
                     f"{_f(r['encoder_minus_camera'])} m", f"{_f(r['encoder_x'] - r['camera_x'])} / "
                     f"{_f(abs(r['encoder_y'] - r['camera_y']))} m", slip])
    head = ["", "final encoder x, y", "final camera x, y", "encoder - camera", "in x / sideways", "slipping"]
    return f"Final positions at t = {_when(runs[0])} s:\n\n" + _table(head, body)


PAPER_PLATOON = {"off": [("4.78, 0.02", "4.87, 0.24"), ("4.17, 0.04", "4.26, 0.18"), ("3.55, 0.03", "3.65, 0.42")],
                 "on": [("4.97, 0.003", "5.02, 0.07"), ("4.36, 0.005", "4.38, 0.06"), ("3.75, 0.002", "3.77, 0.06")]}


def platoon_positions(runs: list[Rows]) -> str:
    """Fig. 5(b, c): the paper's final positions (its Table) beside ours, limit off and on."""
    body = []
    for (label, key), rows in zip((("**without the limit**", "off"), ("**with the limit**", "on")), runs):
        body.append([label, "", "", "", ""])
        for r, (enc, man) in zip(rows, PAPER_PLATOON[key]):
            body.append([str(r["id"]), enc, man, f"{_f(r['encoder_x'])}, {_f(r['encoder_y'])}",
                         f"{_f(r['camera_x'])}, {_f(r['camera_y'])}"])
    head = ["robot", "paper, encoder", "paper, manual", "ours, encoder", "ours, camera"]
    return f"Final positions at t = {_when(runs[0])} s:\n\n" + _table(head, body)


def platoon_summary(runs: list[Rows]) -> str:
    """Fig. 5(b, c): encoder error, drift, spacing and slip of the three paper-platoon runs."""
    labels = ("without the limit", "with the limit", "with 0.8 tau_max (`paper-platoon-conservative`)")
    body = []
    for label, rows in zip(labels, runs):
        in_x = [abs(r["encoder_x"] - r["camera_x"]) for r in rows]
        side = [abs(r["camera_y"]) for r in rows]
        body.append([label, f"{_f(_worst(rows, 'encoder_minus_camera'))} m", _span(in_x, 3, " m"),
                     _span(side, 3, " m"), _mm(_worst(rows, "spacing_rms", followers=True)),
                     _span([r["slip_time"] for r in rows], 2, " s")])
    head = ["", "encoder - camera (worst robot)", "encoder - camera in x", "camera y (sideways)",
            "spacing error RMS (worst follower)", "time slipping (per robot)"]
    return _table(head, body)


def per_robot_table(labels: tuple[str, ...], spacing: bool = True) -> Callable[[list[Rows]], str]:
    """A renderer of one line per run: slip, limit's mu, encoder error (and spacing) per robot."""

    def render(runs: list[Rows]) -> str:
        body = []
        for label, rows in zip(labels, runs):
            line = [label, _slipping(rows), _per_robot(rows, "mu_estimate", 3),
                    _per_robot(rows, "encoder_minus_camera", 1, 100) + " cm"]
            if spacing:
                line += [" / ".join(f"{_f(100 * r['spacing_rms'], 1)} ({_f(100 * r['spacing_max'], 1)})"
                                    for r in rows if r["id"] != 1) + " cm"]
            body.append(line)
        head = ["", "slipping, per robot", "mu estimate at the end", "encoder - camera at the end"]
        return _table(head + (["spacing error RMS (max), per follower"] if spacing else []), body)

    return render


def _stability(rows: Rows) -> StringStability:
    f = [r for r in rows if r["id"] >= 2]
    return stability_of([r["id"] for r in f], [r["spacing_max"] for r in f], [r["spacing_rms"] for r in f])


def string_table(labels: tuple[str, ...]) -> Callable[[list[Rows]], str]:
    """A renderer of a long platoon's string numbers, one line per run."""

    def render(runs: list[Rows]) -> str:
        body = []
        for label, rows in zip(labels, runs):
            ss = _stability(rows)
            worst, at = ss.worst_amplification
            rms = ss.rms_error
            along = ("below 1 µm everywhere (round-off)" if max(rms) < 1e-6 else
                     f"{1e3 * rms[0]:.2g} → {1e3 * rms[-1]:.2g} mm ({1e3 * min(rms):.2g} to {1e3 * max(rms):.2g})")
            body.append([label, _f(sum(r["slip_time"] for r in rows), 1) + " s", along,
                         f"{worst:.2f} (robot {at})", _f(min(ss.amp_rms), 2), f"{ss.mean_amplification:.2f}"])
        head = ["", "slipping, all robots", f"spacing RMS robot 2 → robot {len(runs[0])} (range)",
                "worst ratio robot i / i−1 (RMS)", "smallest ratio", "mean ratio per robot"]
        return _table(head, body)

    return render


def drift_table(labels: list[str], counts: list[int], median_labels: list[str]) -> Callable[[list[Rows]], str]:
    """The drift sweep: largest sideways true final position and total slip per setting;
    `counts` runs per line (more than one: the median over seeds, one line per group)."""

    def render(runs: list[Rows]) -> str:
        import statistics

        body, i = [], 0
        for label, n in zip(labels + median_labels, counts):
            group = runs[i:i + n]
            i += n
            drift = [max(abs(r["truth_y"]) for r in rows) for rows in group]
            slip = [sum(r["slip_time"] for r in rows) for rows in group]
            body.append([label, f"{statistics.median(drift):.3f} m", f"{statistics.median(slip):.1f} s"])
        return _table(["setting (others as bundled, seed 1)", "drift", "slipping, all robots"], body)

    return render


def drift_fit_table(textured: dict, smooth: dict) -> str:
    """The fit of docs/make_drift.py (its `fit` dicts, with and without floor texture)."""
    def cells(d: dict) -> list[str]:
        p = d["ratio_p10_p50_p90"]
        flat = "-" if d["drift_at_dg0_max"] is None else "0 (round-off)" if d["drift_at_dg0_max"] < 1e-6 else (
            f"up to {100 * d['drift_at_dg0_max']:.1f} cm ({100 * d['drift_at_dg0_rms']:.1f} cm RMS)")
        return [f"k = {d['k']:.2f} m, correlation {d['corr_k']:.3f}, residual {100 * d['resid_rms_k']:.1f} cm RMS, "
                f"{100 * d['resid_max_k']:.0f} cm at worst",
                f"residual {100 * d['resid_rms_c']:.1f} cm RMS",
                f"{p[0]:.2f} / {p[1]:.2f} / {p[2]:.2f} m ({d['ratio_min_max'][0]:.2f} to {d['ratio_min_max'][1]:.2f})",
                flat]
    rows = ["drift = k × Δg", "drift = c × Δg × slide time",
            "drift / Δg per robot (\\|Δg\\| > 0.03): 10 / 50 / 90 %", "drift at Δg = 0"]
    a, b = cells(textured), cells(smooth)
    head = [f"fit through the origin ({textured['robots']} robots)", "bundled floor texture",
            "no texture (`surface.variation = 0`)"]
    return _table(head, [[r, x, y] for r, x, y in zip(rows, a, b)])


def _patch(x_min: float, x_max: float) -> str:
    return f"surface.patches=[{{x_min={x_min},x_max={x_max},mu_s=0.12,mu_k=0.12}}]"


_SAFETY_1 = ("limiter.safety=1.0",)
_FLAT = ("surface.variation=0", "surface.wheel_grip_spread=0")
_DRIFT = [("as bundled (`wheel_grip_spread` 0.05, `variation` 0.03)", ())] + [
    (f"`wheel_grip_spread` {g}", (f"surface.wheel_grip_spread={g}",)) for g in (0, 0.1, 0.2, 0.3, 0.5)] + [
    (f"`variation` {v} (floor texture)", (f"surface.variation={v}",)) for v in (0, 0.1, 0.3)] + [
    (f"`mu_k` {m} (kinetic below static: longer slides)", (f"surface.mu_k={m}",)) for m in (0.2, 0.16)] + [
    ("`world.load_transfer = true`", ("world.load_transfer=true",))]
_DRIFT_SEEDS = (0.05, 0.2, 0.3, 0.5)
_STRING30 = [(t, on) for t in ("ring", "chain") for on in ("on", "off")]

BLOCKS: dict[str, Block] = {
    "single": Block((RunKey("paper-single"), RunKey("paper-single-unlimited")), single),
    "platoon-positions": Block((RunKey("paper-platoon-unlimited"), RunKey("paper-platoon")), platoon_positions),
    "platoon-summary": Block((RunKey("paper-platoon-unlimited"), RunKey("paper-platoon"),
                              RunKey("paper-platoon-conservative")), platoon_summary),
    "spill": Block((RunKey("spill"), RunKey("spill-adaptive"), RunKey("spill-shared")), per_robot_table(
        ("fixed nominal limit (`spill`)", "per-robot estimates (`spill-adaptive`)", "shared map (`spill-shared`)"))),
    "spill-moved": Block((RunKey("spill-shared", (_patch(1.6, 3.0),)), RunKey("spill-shared", (_patch(2.0, 3.4),)),
                          RunKey("spill-shared", (_patch(0.8, 2.2),), seed=5)), per_robot_table(
        ("spill at 1.6-3.0 m, seed 1", "spill at 2.0-3.4 m, seed 1", "spill at 0.8-2.2 m, seed 5"))),
    "low-friction": Block((RunKey("low-friction"), RunKey("low-friction-adaptive")), per_robot_table(
        ("fixed nominal limit (`low-friction`)", "adaptive (`low-friction-adaptive`)"))),
    "curve": Block((RunKey("curve-unlimited"), RunKey("curve"), RunKey("curve-circle"),
                    RunKey("curve-circle", _SAFETY_1), RunKey("curve-circle", _SAFETY_1 + _FLAT)), per_robot_table(
        ("no limit (`curve-unlimited`)", "per-wheel limit, Eq. 4 (`curve`)",
         "friction circle (`curve-circle`, `limiter.safety` 0.97)", "friction circle, `limiter.safety` 1.0",
         "friction circle, `limiter.safety` 1.0, floor exactly at mu 0.24 (no texture, identical tyres)"))),
    "platoon-10": Block((RunKey("platoon-10"), RunKey("platoon-10-unlimited")), string_table(
        ("with the limit (`platoon-10`)", "without (`platoon-10-unlimited`)"))),
    "platoon-30": Block(tuple(RunKey("platoon-30", (f'robots.topology="{t}"', f"limiter.enabled={'true' if on == 'on' else 'false'}"))
                              for t, on in _STRING30), string_table(tuple(f"{t}, limit {on}" for t, on in _STRING30)),
                        distributed=False),
    "drift-sweep": Block(tuple(RunKey("paper-platoon-unlimited", s) for _, s in _DRIFT) + tuple(
        RunKey("paper-platoon-unlimited", (f"surface.wheel_grip_spread={g}",), seed) for g in _DRIFT_SEEDS
        for seed in range(1, 6)), drift_table([label for label, _ in _DRIFT], [1] * len(_DRIFT) + [5] * len(_DRIFT_SEEDS),
                                               [f"`wheel_grip_spread` {g}, median of seeds 1-5" for g in _DRIFT_SEEDS]),
                         distributed=False),
}
