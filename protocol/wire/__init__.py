"""The wire contract, owned by no process (docs/contract.md is generated from it).

- `keys`: every key expression, its owner role and message type.
- `messages`: the msgspec structs that travel on those keys.
- `codec`: JSON encode/decode with the contract's version and rejections.
- `limits`: per-field physical ranges a receiver checks before it believes a message.
- `contract`: the generated channel table and JSON Schemas (`platoon schema`).
"""
