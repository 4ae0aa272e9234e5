"""What every process shares, in three parts that import downwards only:

- `protocol.wire`: the public wire contract (keys, messages, codec, per-field limits, the
  generated part of docs/contract.md). Imports nothing of the project.
- `protocol.scenario`: what a run is made of (the scenario schema and loader, robot
  parameters, ranges, faults, the ring's topology). May import `wire`.
- `protocol.runtime`: process plumbing (zenoh options and sessions, the `Node`, the shell
  every process runs in, argument types). May import `wire` and `scenario`.
"""
