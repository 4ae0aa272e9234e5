"""A recording whose file cannot grow still sees its end: the world's summary and the
coordinator's stop are noted even when the writes around them fail (else the recorder
waits for the coordinator's 15 s grace and its SIGTERM)."""
from __future__ import annotations

import errno

import pytest

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.keys import Keys
from platoon_sim.protocol.wire.messages import Clock, Control, WorldSummary
from platoon_sim.recorder.record.recorder import Recorder
from platoon_sim.recorder.record.writer import RecordingWriter

KEYS = Keys("platoon")


class FullDisk(RecordingWriter):
    """A writer whose every message write fails as on a full disk."""

    def write(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")


def test_a_failing_write_raises_after_the_batch_and_the_end_is_still_seen(tmp_path):
    w = FullDisk(tmp_path / "full.mcap", flush_interval=0)
    rec = Recorder(w, KEYS)
    summary = WorldSummary(step=400, t=4.0, steps=400, complete=True, mode="lockstep")
    batch = [(KEYS.clock, codec.encode(Clock(step=400, t=4.0)), 1),
             (KEYS.summary, codec.encode(summary), 2),
             (KEYS.control, codec.encode(Control(command="stop", t=4.0)), 3)]
    with pytest.raises(OSError) as raised:
        rec.on_batch(batch)
    assert raised.value.errno == errno.ENOSPC
    assert rec.world_summary == summary, "the summary after a failed write was dropped with the batch"
    assert rec.stop_requested_at is not None, "the stop after a failed write was dropped with the batch"
    assert rec.done(rec.stop_requested_at + 1.0)
