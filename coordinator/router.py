"""`platoon router`: a zenoh router in a Python process, for machines without `zenohd`.

Stands in for the `eclipse/zenoh` container of docker-compose.yml: clients connect to it
exactly as they would to zenohd, and it takes the same config file (`--zenoh-config`,
e.g. a security set's router.json5 with the passwords and the access-control list).
"""
from __future__ import annotations

import json

import zenoh

from protocol.bus import StopFlag, check_endpoint, data_path_settings, zenoh_log_to_stdout


def run(args) -> int:
    for endpoint in args.listen or []:
        check_endpoint(endpoint, "--listen")
    from coordinator.errors import UserError

    config_file = getattr(args, "zenoh_config", None)
    try:
        conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise UserError(f"cannot read the zenoh config {config_file}: {str(exc).split(' at /')[0]}") from None
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    conf.insert_json5("mode", '"router"')
    if not config_file:  # a security set's router.json5 has them already, and a file of yours wins
        for path, value in data_path_settings(router=True).items():
            conf.insert_json5(path, json.dumps(value))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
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
