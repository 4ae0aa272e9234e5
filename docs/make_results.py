"""Regenerate the numbers and plots of docs/results.md from the bundled scenarios.

Runs each scenario as a real distributed run (`platoon run`, recorded), writes the
report plots to docs/results/<scenario>/ and prints the tables as JSON lines, so the
document can be checked against a fresh run:  .venv/bin/python docs/make_results.py
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ["paper-single", "paper-single-unlimited", "paper-platoon", "paper-platoon-unlimited",
             "paper-platoon-conservative", "spill", "spill-adaptive", "spill-shared", "low-friction", "low-friction-adaptive",
             "curve", "curve-unlimited", "curve-circle", "platoon-10", "platoon-10-unlimited"]
PLOTS = {"paper-single": ["fig5a_position.png"], "paper-single-unlimited": ["fig5a_position.png", "slip_speed.png"],
         "paper-platoon": ["fig5b_x_positions.png", "fig5c_y_positions.png", "torques.png"],
         "paper-platoon-unlimited": ["fig5b_x_positions.png", "fig5c_y_positions.png", "torques.png",
                                     "spacing_errors.png", "slip_speed.png"],
         "spill-adaptive": ["mu_estimate.png", "torques.png"], "spill-shared": ["friction_map.png"], "low-friction-adaptive": ["mu_estimate.png"],
         "curve": ["xy_paths.png", "slip_speed.png"], "curve-circle": ["xy_paths.png", "torques.png"],
         "platoon-10": ["spacing_errors.png"], "platoon-10-unlimited": ["spacing_errors.png", "string_stability.png"]}


def main() -> None:
    names = sys.argv[1:] or SCENARIOS
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            mcap = Path(tmp) / f"{name}.mcap"
            out = subprocess.run([sys.executable, "-m", "platoon_sim.coordinator.cli", "run", name, "--record", str(mcap),
                                  "--quiet", "--json", "--listen", "tcp/127.0.0.1:17555", "--log-dir",
                                  f"{tmp}/logs"], cwd=ROOT, capture_output=True, text=True)
            line = [x for x in out.stdout.splitlines() if x.startswith("{")]
            if not line:
                print(out.stderr, file=sys.stderr)
                continue
            result = json.loads(line[-1])
            print(json.dumps({"scenario": name, "robots": [
                {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()
                 if k in ("id", "encoder_x", "encoder_y", "camera_x", "camera_y", "encoder_minus_camera",
                          "spacing_rms", "spacing_max", "slip_time", "max_slip_speed", "mu_estimate")}
                for r in result["robots"]]}), flush=True)
            if name in PLOTS:
                rep = Path(tmp) / f"{name}-report"
                subprocess.run([sys.executable, "-m", "platoon_sim.coordinator.cli", "report", str(mcap), "--out", str(rep)],
                               cwd=ROOT, capture_output=True)
                dest = ROOT / "docs" / "results" / name
                dest.mkdir(parents=True, exist_ok=True)
                for png in PLOTS[name]:
                    if (rep / png).exists():
                        (dest / png).write_bytes((rep / png).read_bytes())


if __name__ == "__main__":
    main()
