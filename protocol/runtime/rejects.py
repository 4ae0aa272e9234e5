"""Rejected messages, counted per key with a bound: past `max_keys` distinct keys the rest are
counted together, so a flood of made-up keys cannot grow a process's memory or its report.
The one counter of every process that checks what it receives (the Node, the recorder)."""
from __future__ import annotations


class RejectCounts:
    def __init__(self, namespace: str, max_keys: int = 256):
        self.total = 0
        self.by_key: dict[str, int] = {}
        self.max_keys = max_keys
        self._other = f"{namespace}/(other keys)"

    def add(self, key: str) -> tuple[str, int]:
        """Count one rejection on `key`: the key it was filed under and that key's count so far."""
        self.total += 1
        if key not in self.by_key and len(self.by_key) >= self.max_keys:
            key = self._other
        n = self.by_key[key] = self.by_key.get(key, 0) + 1
        return key, n
