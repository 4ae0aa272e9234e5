"""What the tests' own Foxglove WebSocket clients share.

foxglove-sdk 0.30's server sends a new channel's advertise to a connected client before it
registers the channel for that client: a subscription sent back at once can be refused with
the status "Unknown channel ID: N" (seen on a loaded machine), and nothing ever comes on that
channel. A client that wants the channel subscribes again (docs/recording.md, Foxglove).
"""
from __future__ import annotations

import collections
import re
import time

_REFUSED = re.compile(r"Unknown channel ID: (\d+)")
RESUBSCRIBE_DELAY_S = 0.05
RESUBSCRIBE_MAX = 20  # per channel: a channel that stays unknown is gone, not racing


def refused_channel(msg: dict) -> int | None:
    """The channel id of a status that refused a subscription to an unknown channel, else None."""
    if msg.get("op") != "status":
        return None
    match = _REFUSED.fullmatch(str(msg.get("message", "")))
    return int(match[1]) if match else None


class Refusals:
    """One connection's refused subscriptions, counted per channel."""

    def __init__(self):
        self.count: collections.Counter[int] = collections.Counter()

    def retry(self, msg: dict, wanted) -> int | None:
        """The channel to subscribe to again (after a short wait) if `msg` refused one of the
        `wanted` channel ids and it has not been refused RESUBSCRIBE_MAX times; else None."""
        cid = refused_channel(msg)
        if cid is None or cid not in wanted:
            return None
        self.count[cid] += 1
        if self.count[cid] > RESUBSCRIBE_MAX:
            return None
        time.sleep(RESUBSCRIBE_DELAY_S)
        return cid
