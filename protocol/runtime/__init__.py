"""Process plumbing shared by every role: zenoh options, the `Node`, the process shell.

- `bus`: bus options (flags, environment, zenoh config, credentials) and the `Node`
  (a zenoh session with the contract's checks on what it sends and accepts).
- `shell`: `run_process`, the loop every world/robot/recorder process runs in.
- `argtypes`: argparse value types with range checks and one wording.
"""
