"""What the tests share, in one place.

- `processes`: free ports, `platoon` and `python -m` as real child processes, zenoh sessions.
- `runs`: a whole `platoon run` as a test drives it (`Run`, `Recorded`), MCAP read back,
  and the session's shared runs (`SharedRuns`, one for all xdist workers).
- `alone`: `@pytest.mark.alone`, a test about pace that runs with no other test beside it.
- `recordings`: small recordings with known contents, and a bus listener.
- `schemas`: a tiny JSON Schema checker.
- `foxglove_ws`: what the tests' Foxglove WebSocket clients share (the SDK's subscribe race).
- `netns`: a host of the test's own in a network namespace, with a link to cut.
- `hostile_files`: a corpus of broken and hostile recordings.
- `wheelhouse`: wheels of the installed dependencies, for install tests without network.
"""
