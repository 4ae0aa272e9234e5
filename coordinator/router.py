"""`platoon router`: a zenoh router in a Python process, for machines without `zenohd`.

Stands in for the `eclipse/zenoh` container of docker-compose.yml: clients connect to it
exactly as they would to zenohd.
"""
from __future__ import annotations

import json

import zenoh

from protocol.bus import StopFlag, check_endpoint


def run(args) -> int:
    for endpoint in args.listen or []:
        check_endpoint(endpoint, "--listen")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(args.listen or ["tcp/127.0.0.1:7447"]))
    stop = StopFlag()
    session = zenoh.open(conf)
    print(f"zenoh router listening on {', '.join(args.listen or ['tcp/127.0.0.1:7447'])}", flush=True)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
    return 0
