"""When a run is over, and whether it went right: decided from what the coordinator saw.

In an open run anyone can publish a `world/summary`; the coordinator takes one as the end
only when it fits the clock it watched (`SummaryGate`): a complete summary is for the
last step, the clock is within one clock period of it, and the clock does not move past
it while the summary settles (a world still stepping is not at its end). `recording_fault`
says why a recording is not complete (a recorder that failed, a file never finished, a
report of missing messages), for the run's last line and exit status.
"""
from __future__ import annotations

from dataclasses import dataclass

from platoon_sim.protocol.wire.keys import CLOCK_EVERY

SETTLE_S = 0.3  # wall s a summary waits for the clock to show the world stopped at it


@dataclass
class SummaryGate:
    steps: int  # the scenario's steps
    pending: object = None  # a WorldSummary not yet taken
    pending_at: float = 0.0
    clock: int = 0  # the newest clock step seen

    def on_summary(self, msg, now: float) -> None:
        self.pending, self.pending_at = msg, now

    def on_clock(self, step: int) -> None:
        self.clock = step

    def decide(self, now: float):
        """(summary taken, None), (None, why it is rejected) or (None, None) to wait."""
        msg = self.pending
        if msg is None:
            return None, None
        why = None
        if msg.complete and msg.step != self.steps:
            why = f"a complete summary at step {msg.step} of a run of {self.steps}"
        elif self.clock > msg.step:
            why = f"a summary at step {msg.step} while the world's clock is at step {self.clock}"
        elif now - self.pending_at < SETTLE_S:
            return None, None
        elif self.clock < msg.step - CLOCK_EVERY:
            why = f"a summary at step {msg.step} while the world's clock is at step {self.clock}"
        self.pending = None
        return (None, why) if why else (msg, None)


def recording_fault(record_returncode: int | None, record_log_tail: str, completeness: dict | None) -> str | None:
    """Why the recording is not complete (one line), or None when it is."""
    if record_returncode not in (0, None):
        errors = [line.split("error:", 1)[1].strip() for line in record_log_tail.splitlines() if "error:" in line]
        return (errors[-1] if errors else f"the recorder exited with status {record_returncode}")
    if completeness is None:
        return "the recorder did not finish the file (no completeness report in it)"
    if not completeness.get("complete") and completeness.get("missing_total"):
        return "messages are missing from the file (see above)"
    return None
