"""MCAP recorder, reader, info and replay of a platoon run (docs/recording.md).

- `recorder.mcap_writer`: thread-safe MCAP writer with zstd chunks flushed on a wall-clock
  interval, so a killed recorder loses at most the last interval.
- `recorder.foxglove`: Foxglove JSON schemas and the derived channels (TF, scene, poses).
- `recorder.process`: the `platoon record` process (subscribes to everything under NS).
- `recorder.reader`: reading a recording, complete or cut short by a kill.
- `recorder.info`: `platoon info FILE`.
- `recorder.replay`: `platoon replay FILE`, republishing a recording on zenoh.
- `recorder.summary`: the paper's results table, fed live by the coordinator or from a file.
- `recorder.report`, `recorder.plots`: `platoon report` / `platoon compare` and the Fig. 5-style PNGs.

See docs/recording.md.
"""
