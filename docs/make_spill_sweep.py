"""Where the shared friction map protects the platoon: `spill-shared` with its spill moved.

In-process runs of `spill-shared` (estimator.shared_map) with the mu = 0.12 patch at four
positions (the bundled 1.2-2.6 m among them) x seeds 1-6. Per position and robot: the
time it slid (min-max over the seeds), its slide episodes (gaps under 0.1 s merged), where
along x the slides happened, and the two things the map is for (`judge`): slides of a
follower on floor a robot ahead of it had crossed after the platoon's first measurement of
the patch, and the leader's slide episodes on the patch. Prints the markdown table
of docs/results.md, "A spill the limit does not know about" (docs/make_results.py writes it there).
Rerun:  .venv/bin/python docs/make_spill_sweep.py  (~30 s)
"""
from __future__ import annotations

import numpy as np

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario

POSITIONS = ((1.2, 2.6), (0.8, 2.2), (1.6, 3.0), (2.0, 3.4))
SEEDS = range(1, 7)
MERGE = 10  # steps: slides closer than this are one episode


def episodes(sliding: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step of each slide episode of one robot."""
    steps = np.flatnonzero(sliding)
    out: list[tuple[int, int]] = []
    for k in steps:
        if out and k - out[-1][1] <= MERGE:
            out[-1] = (out[-1][0], k)
        else:
            out.append((k, k))
    return out


def judge(slipping: np.ndarray, x: np.ndarray, first_obs: int | None) -> tuple[list[int], int]:
    """(per robot: steps it slid on floor that a robot ahead of it, a lower id, had already
    driven over, in slides that began once the platoon's first measurement had been made;
    the leader's slide episodes). slipping, x: [step, robot]; the platoon drives +x, the
    patch is the only floor that slides. A slide that began before anybody had measured
    anything could not have been warned of."""
    reached = np.maximum.accumulate(x, axis=0)  # how far each robot had got by each step
    covered = []
    for i in range(x.shape[1]):
        ks = [k for a, b in episodes(slipping[:, i]) if first_obs is not None and a >= first_obs
              for k in range(a, b + 1) if slipping[k, i]]
        covered.append(sum(1 for k in ks if i and reached[k, :i].max() >= x[k, i]))
    return covered, len(episodes(slipping[:, 0]))


def run(x_min: float, x_max: float, seed: int, sets: tuple[str, ...] = ()) -> list[dict]:
    """Per robot of one run: slide time, episodes, time slid on covered floor (`judge`), where."""
    patch = f"surface.patches=[{{x_min={x_min},x_max={x_max},mu_s=0.12,mu_k=0.12}}]"
    res = run_inprocess(load_scenario("spill-shared", [patch, *sets], seed=seed))
    slipping = res.trace["slipping"].reshape(len(res.trace["t"]), res.summary.n, -1).any(axis=2)
    x = res.trace["truth_pose"][:, :, 0]
    dt = res.summary.dt
    first = min((o.step for o in res.observations), default=None)
    covered, _ = judge(slipping, x, first)
    rows = []
    for i in range(res.summary.n):
        eps = episodes(slipping[:, i])
        rows.append({"slide": float(slipping[:, i].sum() * dt), "episodes": len(eps), "covered": covered[i] * dt,
                     "where": [(float(x[a, i]), float(x[b, i])) for a, b in eps]})
    return rows


def table() -> str:
    """The markdown table of docs/results.md (its block `spill-sweep`)."""
    lines = ["| spill x [m] | robot | slid [s], seeds 1-6 | episodes | on floor a robot ahead had crossed [s] "
             "| where it slid, x [m] (seed 1) |", "| --- | --- | --- | --- | --- | --- |"]
    for x_min, x_max in POSITIONS:
        per_seed = [run(x_min, x_max, seed) for seed in SEEDS]
        for i in range(len(per_seed[0])):
            slides = [r[i]["slide"] for r in per_seed]
            eps = [r[i]["episodes"] for r in per_seed]
            cov = max(r[i]["covered"] for r in per_seed)
            where = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in per_seed[0][i]["where"]) or "-"
            lines.append(f"| {x_min}-{x_max} | {i + 1} | {min(slides):.2f}-{max(slides):.2f} | "
                         f"{min(eps)}-{max(eps)} | {'-' if i == 0 else f'{cov:.2f}'} | {where} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    print(table(), end="")


if __name__ == "__main__":
    main()
