"""What a recording should hold and what it lacks, per channel.

The world's end-of-run `world/summary` says how many messages it published on each of
its channels; each robot numbers its states (`seq`). Comparing those with what arrived
gives the messages lost between the bus and the file, which the recorder writes into the
file (metadata `completeness`) so that `platoon info` can say what is missing instead of
calling the file complete. Without a world summary (the world died) truth steps that
never arrived between the first and the last one are counted instead.
"""
from __future__ import annotations

from platoon_sim.protocol.wire.keys import Keys
from platoon_sim.protocol.wire.messages import CameraPoses, Clock, Sensors, State, Truth, WorldSummary

WORLD_CHANNELS = ("world/truth", "camera/poses", "sim/clock", "robot/{id}/sensors")


class Completeness:
    def __init__(self, keys: Keys):
        self.keys = keys
        self.received: dict[str, int] = {name: 0 for name in WORLD_CHANNELS}
        self.state_seqs: dict[int, set[int]] = {}
        self.truth_steps: set[int] = set()

    def on_message(self, key: str, msg) -> None:
        fn = self.handler(key, type(msg))
        if fn is not None:
            fn(msg)

    def handler(self, key: str, kind: type):
        """What counts a message of type `kind` on `key` (`fn(msg)`), or None when it is
        not counted; made once per key by the recorder."""
        received = self.received
        if issubclass(kind, State):
            rid = Keys.robot_id(key)
            if rid is None:
                return None
            seqs = self.state_seqs

            def state(msg: State) -> None:
                seqs.setdefault(rid, set()).add(msg.seq)
            return state
        if issubclass(kind, Truth):
            steps = self.truth_steps

            def truth(msg: Truth) -> None:
                received["world/truth"] += 1
                steps.add(msg.step)
            return truth
        for cls, name in ((CameraPoses, "camera/poses"), (Clock, "sim/clock"), (Sensors, "robot/{id}/sensors")):
            if issubclass(kind, cls):
                def count(msg, name=name) -> None:
                    received[name] += 1
                return count
        return None

    def report(self, summary: WorldSummary | None, wanted=None, robots: int | None = None) -> dict:
        """{"missing": {channel: n}, "missing_total", "world_summary", "complete", ...}.

        `wanted(key)` (a recorder told to record only some channels): only those channels
        are counted. The world counts `robot/{id}/sensors` over all robots, so that family
        is counted only when every robot's sensors were recorded (robots 1..`robots`, or
        the robots seen); "not_counted" lists what could not be checked."""
        missing: dict[str, int] = {}
        not_counted: list[str] = []
        ids = range(1, robots + 1) if robots else sorted(self.state_seqs) or [1]
        if summary is not None:
            for name in WORLD_CHANNELS:
                if wanted is not None:
                    keys = [self.keys.key(name, rid) for rid in ids] if "{id}" in name else [self.keys.key(name)]
                    hits = [wanted(k) for k in keys]
                    if not any(hits):
                        continue
                    if not all(hits):
                        not_counted.append(self.keys.key(name))
                        continue
                lost = summary.published.get(name, 0) - self.received[name]
                if lost > 0:
                    missing[self.keys.key(name)] = lost
        elif self.truth_steps:
            lo, hi = min(self.truth_steps), max(self.truth_steps)
            lost = hi - lo + 1 - len(self.truth_steps)
            if lost > 0:
                missing[self.keys.truth] = lost
        for rid, seqs in sorted(self.state_seqs.items()):
            lost = max(seqs) + 1 - len(seqs)
            if lost > 0:
                missing[self.keys.state(rid)] = lost
        total = sum(missing.values())
        out = {"not_counted": not_counted} if not_counted else {}
        gaps = self.truth_gaps(summary) if self.keys.truth in missing else []
        if gaps:
            out["missing_truth_steps"] = gaps
        return out | {"missing": missing, "missing_total": total, "world_summary": summary is not None,
                "run_complete": bool(summary and summary.complete),
                "deadline_misses": summary.deadline_misses if summary else None,
                "complete": bool(summary and summary.complete and total == 0)}

    def truth_gaps(self, summary: WorldSummary | None) -> list[list[int]]:
        """Inclusive [first, last] ranges of steps whose truth never arrived (the world
        publishes one per step, 0 to its last step), to say where a loss happened."""
        if summary is None and not self.truth_steps:
            return []
        last = summary.step if summary is not None else max(self.truth_steps)
        first = 0 if summary is not None else min(self.truth_steps)
        gaps: list[list[int]] = []
        for step in range(first, last + 1):
            if step in self.truth_steps:
                continue
            if gaps and gaps[-1][1] == step - 1:
                gaps[-1][1] = step
            else:
                gaps.append([step, step])
        return gaps


def missing_text(report: dict) -> str:
    """"KEY N, KEY N" for a report's missing messages, with the steps of the truth that
    never arrived (empty when nothing is missing)."""
    missing = report.get("missing") or {}
    text = ", ".join(f"{k} {n}" for k, n in sorted(missing.items()))
    gaps = report.get("missing_truth_steps") or []
    if gaps:
        text += " (truth of step " + ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in gaps) + ")"
    return text


def from_metadata(metadata: dict[str, dict[str, str]]) -> dict | None:
    """The recorder's completeness report stored in a file's metadata (None: none stored,
    e.g. a v1 file or a recorder that was killed before it could write it)."""
    import json

    md = metadata.get("completeness")
    if not md or not isinstance(md, dict):
        return None
    out = {}
    for k, v in md.items():
        try:
            out[k] = json.loads(v)
        except (ValueError, TypeError, RecursionError):
            out[k] = v
        if k in _SHAPES and not _SHAPES[k](out[k]):
            out[k] = None if k != "complete" else False  # garbage: not trusted, never a crash
            out.setdefault("garbage", []).append(k)
    if not isinstance(out.get("complete"), bool):
        out["complete"] = False
    return out


def _counts(v) -> bool:
    return isinstance(v, dict) and all(isinstance(k, str) and type(n) is int for k, n in v.items())


def _ranges(v) -> bool:
    return isinstance(v, list) and all(isinstance(r, list) and len(r) == 2
                                       and all(type(x) is int for x in r) for r in v)


#: the type of each field of a completeness report (a garbage value is dropped)
_SHAPES = {"missing": _counts, "rejected_by_key": _counts, "missing_truth_steps": _ranges,
           "missing_total": lambda v: type(v) is int, "rejected": lambda v: type(v) is int,
           "deadline_misses": lambda v: v is None or type(v) is int,
           "complete": lambda v: type(v) is bool, "run_complete": lambda v: type(v) is bool,
           "world_summary": lambda v: type(v) is bool}


def contract_version(metadata: dict[str, dict[str, str]]) -> int:
    """The contract version a recording was made with (files without one are v1)."""
    try:
        return int(metadata.get("recording", {}).get("contract_version", 1))
    except ValueError:
        return 1
