"""Hosts of the tests' own: a network namespace joined to this one by a veth pair, whose
link a test can cut and restore (this kernel has no netem)."""
from __future__ import annotations

import os
import shutil
import subprocess


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


class VethHost:
    """A network namespace `ns` at 10.77.X.2, reachable from here at 10.77.X.1."""

    def __init__(self, tag: int):
        self.ns, self.host_if, self.ns_if = f"plt{tag}", f"plh{tag}", f"pln{tag}"
        octet = tag % 250 + 1
        self.host_ip, self.ns_ip = f"10.77.{octet}.1", f"10.77.{octet}.2"
        _ip("netns", "add", self.ns)
        try:
            _ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
            _ip("link", "set", self.ns_if, "netns", self.ns)
            _ip("addr", "add", f"{self.host_ip}/24", "dev", self.host_if)
            _ip("link", "set", self.host_if, "up")
            for cmd in (["addr", "add", f"{self.ns_ip}/24", "dev", self.ns_if], ["link", "set", self.ns_if, "up"],
                        ["link", "set", "lo", "up"]):
                _ip("netns", "exec", self.ns, "ip", *cmd)
        except Exception:
            self.remove()
            raise

    def link(self, up: bool) -> None:
        _ip("link", "set", self.host_if, "up" if up else "down")

    def remove(self) -> None:
        _ip("link", "del", self.host_if, check=False)
        _ip("netns", "del", self.ns, check=False)


def can_make_namespaces() -> bool:
    return shutil.which("ip") is not None and os.geteuid() == 0
