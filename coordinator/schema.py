"""`platoon schema [KEY]`: the wire contract's channels and each message's JSON Schema."""
from __future__ import annotations


from platoon_sim.protocol import jsonout
from platoon_sim.protocol.errors import UserError
from platoon_sim.protocol.wire.contract import DOC, find, message_schema, write_doc
from platoon_sim.protocol.wire.keys import CHANNELS, CONTRACT_VERSION


DESCRIPTION = ("Without KEY: every channel of the contract (docs/contract.md). With KEY "
               "(a pattern like robot/{id}/state, or a key like platoon/robot/2/state): "
               "the JSON Schema of its message.")


def add_arguments(p) -> None:
    p.add_argument("key", nargs="?", default=None)
    p.add_argument("--write-doc", action="store_true", help="regenerate docs/contract.md from the code")


def run(args) -> int:
    """`platoon schema [KEY]`: the JSON Schema of one channel's message, or the channel list."""
    if args.write_doc:
        changed = write_doc()
        print(f"{DOC}: {'updated' if changed else 'already up to date'}")
        return 0
    if not args.key:
        width = max(len(ch.pattern) for ch in CHANNELS)
        print(f"contract version {CONTRACT_VERSION}; `platoon schema KEY` prints a message's JSON Schema")
        for ch in CHANNELS:
            name = ch.struct.__name__ if ch.struct else "-"
            flag = "" if ch.current else f"  (v{', v'.join(map(str, ch.versions))} only)"
            print(f"  {ch.pattern:<{width}}  {name:<13} {ch.publisher} -> {ch.subscribers}{flag}")
        return 0
    ch = find(args.key)
    if ch is None:
        raise UserError(f"no channel `{args.key}` in the contract; known: "
                        + ", ".join(c.pattern for c in CHANNELS))
    sch = message_schema(ch)
    if sch is None:
        print(jsonout.dumps({"key": ch.pattern, "doc": ch.doc, "schema": None}, indent=2))
    else:
        print(jsonout.dumps(sch, indent=2, sort_keys=True))
    return 0
