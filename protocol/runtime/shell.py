"""Start-up and shutdown of a run's process, written once for the world and the robots.

The sequence: open the session, fetch the resolved scenario from `NS/config`, build the
process (it declares its subscribers), declare the liveliness token, wait until every
peer's token is visible and declare the ready token (the coordinator's start gate), run,
and close everything on the way out. Every process also watches the coordinator's token:
when the coordinator is gone (killed, host lost) it stops within a second or two instead
of being orphaned.
"""
from __future__ import annotations

import gc
import logging
import sys
import threading
import time
from typing import Callable, Protocol

from platoon_sim.protocol.runtime.bus import Node, StopFlag

from platoon_sim.protocol.runtime.options import BusOptions, use_one_zenoh_thread, zenoh_log_to_stdout
from platoon_sim.protocol.scenario.spec import Scenario, ScenarioError, expected_processes, from_json

COORDINATOR_GRACE = 1.0  # s a missing coordinator token is tolerated (a blip is not a death)


class Process(Protocol):
    def run(self) -> int: ...

    def close(self) -> None: ...


def setup_logging(role: str, rid: int | str = 0) -> logging.Logger:
    name = f"robot {rid}" if role == "robot" else role
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {name} %(levelname)s %(message)s")
    return logging.getLogger(f"platoon.{role}")


def settle_memory() -> None:
    """Move every object made so far out of the garbage collector's sight.

    Imports and set-up leave ~5*10^4 long-lived objects; without this, the first full
    collections come a few steps into the run, in every process at once (a pause of
    several ms each, which in real time is a missed deadline per robot). No collection
    first: it would cost ~30 ms of start-up per process for little garbage.
    """
    gc.freeze()


def watch_coordinator(node: Node, stop: StopFlag, say: Callable[[str], None]) -> None:
    """Stop this process once the coordinator's liveliness token has gone for good."""
    state = {"seen": False}

    def on_change(key: str, alive: bool) -> None:
        if alive:
            state["seen"] = True
            return
        if not state["seen"]:
            return
        t0 = time.monotonic()
        state["seen"] = False

        def later() -> None:
            while time.monotonic() - t0 < COORDINATOR_GRACE:
                if state["seen"] or stop:
                    return
                time.sleep(0.05)
            if not state["seen"] and not stop:
                say("the coordinator is gone (its liveliness token disappeared): stopping")
                stop.set()

        threading.Thread(target=later, daemon=True).start()

    node.watch(node.keys.alive("coordinator"), on_change)


def run_process(args, role: str, rid: int, build: Callable[[Node, Scenario, StopFlag], Process],
                identity: str | None = None) -> int:
    """The whole life of a world, robot or robot host process (`identity`: the credential
    it joins with, if not its role's); returns its exit status."""
    log = setup_logging(role, rid)
    use_one_zenoh_thread()
    zenoh_log_to_stdout()
    stop = StopFlag()
    try:
        node = Node(BusOptions.from_args(args), role, rid, identity=identity)
    except Exception as exc:  # zenoh could not open: bad endpoint, port in use
        log.error("cannot join the bus: %s", exc)
        return 2
    proc = None
    try:
        watch_coordinator(node, stop, log.error)
        try:
            scenario = from_json(node.fetch_config(stop=stop))
        except (TimeoutError, ScenarioError) as exc:
            if stop:
                return 0
            log.error("%s", exc)
            return 2
        node.block_data = scenario.sim.mode == "lockstep"  # lockstep slows down rather than lose
        try:
            proc = build(node, scenario, stop)
        except ValueError as exc:  # e.g. a robot id not in the scenario
            log.error("%s", exc)
            return 2
        settle_memory()
        getattr(proc, "announce", node.announce)()  # a robot host announces each of its robots
        missing = node.ready(expected_processes(scenario), stop=stop)
        if missing:
            log.warning("still not seeing %s; starting anyway", ", ".join(missing))
        return proc.run()
    finally:
        if proc is not None:
            proc.close()
        node.report_rejected()
        node.close()
