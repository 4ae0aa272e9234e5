"""What `platoon run` checks before it starts anything: the recording it would overwrite and
the port it would listen on.

A recording is the only copy of a run: like `ros2 bag record`, an explicit `--record FILE`
that exists is refused unless `--overwrite` says so. The default endpoint (7447) is also
zenoh's own default, so a router (zenohd, rmw_zenoh's) may hold it: a run that was not
given an endpoint then takes a free port and says which; an endpoint the user named stays
strict (a busy one fails, naming it).
"""
from __future__ import annotations

import errno
import socket

from platoon_sim.protocol.errors import UserError
from platoon_sim.protocol.runtime.argtypes import refuse_existing


def check_record_path(record: str | None, overwrite: bool) -> None:
    """Refuse an explicit `--record FILE` that exists, unless `overwrite` (one line, exit 2)."""
    refuse_existing("--record", record, overwrite)


def check_foxglove(address: str) -> None:
    """`--foxglove [HOST:]PORT` on a port someone holds: one line now, not a failed recorder later."""
    from platoon_sim.recorder.formats.live_view import parse_address

    host, port = parse_address(address)
    if port and port_taken(host, port):
        raise UserError(f"--foxglove {address}: port {port} is in use (another live view or run?); "
                        "pick another, or 0 for any free port")


def port_taken(host: str, port: int) -> bool:
    """Whether a TCP listener on `host:port` could not be opened now (someone holds it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            return exc.errno in (errno.EADDRINUSE, errno.EACCES)
    return False


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on `host` that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def default_listen(default: str) -> tuple[str, str | None]:
    """The endpoint to listen on when the user named none, and the line to print when the
    default (`tcp/HOST:PORT`) is taken and a free port replaces it (else None)."""
    proto, _, address = default.partition("/")
    host, _, port = address.rpartition(":")
    if proto != "tcp" or not port.isdigit() or not port_taken(host, int(port)):
        return default, None
    chosen = f"tcp/{host}:{free_port(host)}"
    return chosen, (f"port {port} is taken (a zenoh router?): this run listens on {chosen} instead "
                    "(--listen ENDPOINT to choose; an endpoint you name is never replaced)")
