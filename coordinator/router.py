"""`platoon router`: a zenoh router in a Python process, for machines without `zenohd`.

Stands in for the `eclipse/zenoh` container of docker-compose.yml: clients connect to it
exactly as they would to zenohd, and it takes the same config file (`--zenoh-config`,
e.g. a security set's router.json5 with the passwords and the access-control list).
"""
from __future__ import annotations

import zenoh

from platoon_sim.protocol.runtime.bus import StopFlag

from platoon_sim.protocol.runtime.options import BusOptions, check_endpoint, zenoh_log_to_stdout


def add_arguments(p) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="a zenoh JSON5 config, e.g. a security set's router.json5 (passwords and ACL)")


def run(args) -> int:
    for endpoint in args.listen or []:
        check_endpoint(endpoint, "--listen")
    from platoon_sim.protocol.errors import UserError

    config_file = getattr(args, "zenoh_config", None)
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    try:  # the coordinator's own router config: the file, then mode, listen and the data-path settings
        conf = BusOptions(listen=listen, config_file=config_file, mode="router").zenoh_config()
    except zenoh.ZError as exc:
        raise UserError(f"cannot read the zenoh config {config_file}: {str(exc).split(' at /')[0]}") from None
    stop = StopFlag()
    zenoh_log_to_stdout()
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise UserError(f"cannot start the router on {', '.join(listen)}: {str(exc).split(' at /')[0]}") from None
    secured = " (access control on)" if conf.get_json("access_control/enabled") == "true" else ""
    print(f"zenoh router listening on {', '.join(listen)}{secured}", flush=True)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
    return 0
