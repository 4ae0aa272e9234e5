"""Recordings: writing everything on the bus to MCAP, reading it back, replaying it, and
other tools' formats (docs/recording.md).

- `recorder.record`: the `platoon record` process, the MCAP writer, completeness metadata.
- `recorder.read`: reading a recording (complete or cut short), integrity and recovery,
  `platoon info`.
- `recorder.replay`: `platoon replay`: sources, pause/step/seek controls, the timeline.
- `recorder.formats`: Foxglove (schemas, derived channels, the live view) and ROS 2 bags.

The analysis of a recording (the paper's table, plots) is `analysis`, not here.
"""
