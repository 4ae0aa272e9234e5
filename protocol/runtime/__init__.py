"""Process plumbing shared by every role: zenoh options, the `Node`, the process shell.

- `options`: how a process joins the bus (flags, environment, the zenoh config, credentials).
- `bus`: the `Node` (a zenoh session with the contract's checks on what it sends and
  accepts) and the subscriber helpers that keep Python off the hot path.
- `orphans`: a child of `platoon run` never outlives it.
- `shell`: `run_process`, the loop every world/robot/recorder process runs in.
- `argtypes`: argparse value types with range checks and one wording.
"""
