"""The `platoon` command: one entry point, a sub-command per job.

Imports are done inside each sub-command so that `platoon --help` and the process
sub-commands start fast and pull in only what they use.
"""
from __future__ import annotations

import argparse
import sys

from protocol.argtypes import bounded
from protocol.bus import BusOptionError, add_bus_args

EPILOG = """\
examples:
  platoon run paper-platoon                      the paper's 3-robot platoon, recorded, with its table
  platoon run paper-single --set limiter.enabled=false
  platoon run scenarios/curve.toml --seed 7 --record runs/curve.mcap
  platoon params --set limiter.safety=0.8        tau_max and what follows from the parameters
  platoon report runs/paper-platoon.mcap         the paper's table and Fig. 5 plots from a recording
  platoon export runs/paper-platoon.mcap --ros2 runs/paper-platoon-bag   the same run as a ROS 2 bag
  platoon scenarios                              the bundled scenarios
"""


from coordinator.errors import UserError  # noqa: E402  (re-exported: `from coordinator.cli import UserError`)


class _Parser(argparse.ArgumentParser):
    """Argument errors in one line naming the flag (exit 2), not the usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _set_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set limiter.safety=0.8 (repeatable; "
                        "values are TOML: numbers, true/false, [arrays], \"strings\")")


#: sub-commands started once per process of a run: their parser is built alone, so a
#: robot or the world does not import the recorder, rich or mcap just to read its flags
PROCESS_ROLES = ("world", "robot")


ROBOT_ID = bounded(int, 1, 10000, "a robot id")


def _role_parser(role: str) -> argparse.ArgumentParser:
    parser = _Parser(prog=f"platoon {role}")
    if role == "robot":
        parser.add_argument("--id", type=ROBOT_ID, required=True, help="robot id, 1 (leader) to N")
        parser.set_defaults(func=lambda a: __import__("robot_agent.process", fromlist=["run"]).run(a))
    else:
        parser.set_defaults(func=lambda a: __import__("world.process", fromlist=["run"]).run(a))
    add_bus_args(parser)
    parser.set_defaults(command=role)
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="platoon", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Distributed simulator of differential-drive robots with wheel slip, in a platoon.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    from coordinator import run as run_mod
    p = sub.add_parser("run", help="run a scenario: world, recorder and one process per robot",
                       description=run_mod.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="a bundled scenario name (see `platoon scenarios`) or a TOML file")
    _set_args(p)
    run_mod.add_arguments(p)
    add_bus_args(p)
    p.set_defaults(func=run_mod.run)

    from coordinator import study_cli
    p = sub.add_parser("sweep", help="a study: in-process runs over a grid, seeds and random draws, on Dask")
    p.add_argument("scenario")
    _set_args(p)
    study_cli.add_arguments(p)
    p.set_defaults(func=lambda a: __import__("coordinator.sweep", fromlist=["run"]).run(a))

    p = sub.add_parser("world", help="the world process (true dynamics and camera); started by `run`")
    add_bus_args(p)
    p.set_defaults(func=lambda a: __import__("world.process", fromlist=["run"]).run(a))

    p = sub.add_parser("robot", help="one robot's process (encoders, odometry, controller, limiter)")
    p.add_argument("--id", type=ROBOT_ID, required=True, help="robot id, 1 (leader) to N")
    add_bus_args(p)
    p.set_defaults(func=lambda a: __import__("robot_agent.process", fromlist=["run"]).run(a))

    from recorder import process as rec_mod
    p = sub.add_parser("record", help="record everything on the bus to an MCAP file")
    rec_mod.add_arguments(p)
    add_bus_args(p)
    p.set_defaults(func=rec_mod.run)

    from recorder import replay as replay_mod
    p = sub.add_parser("replay", help="republish a recording on zenoh with its original timing")
    add_bus_args(p)  # first: replay's add_arguments then makes --namespace default to the file's
    replay_mod.add_arguments(p)
    p.set_defaults(func=replay_mod.run)

    from recorder import info as info_mod
    p = sub.add_parser("info", help="duration, channels, counts and scenario of a recording")
    info_mod.add_arguments(p)
    p.set_defaults(func=info_mod.run)

    from recorder import ros2_export  # rosbags is imported only when the command runs
    p = sub.add_parser("export", help="a recording for other tools: --ros2 DIR writes a ROS 2 bag")
    ros2_export.add_arguments(p)
    p.set_defaults(func=ros2_export.run)

    p = sub.add_parser("report", help="the paper's table and Fig. 5-style plots from a recording, or a study's table")
    p.add_argument("file", help="an MCAP recording, or the --out folder of `platoon sweep`")
    p.add_argument("--out", default=None, help="folder for the PNG plots (default: next to the file)")
    p.add_argument("--no-plots", action="store_true", help="tables only")
    p.set_defaults(func=lambda a: __import__("coordinator.study_report", fromlist=["run"]).run(a))

    p = sub.add_parser("compare", help="two recordings side by side (e.g. limited against unlimited)")
    p.add_argument("a")
    p.add_argument("b")
    p.set_defaults(func=lambda a: __import__("recorder.report", fromlist=["run_compare"]).run_compare(a))

    p = sub.add_parser("params", help="robot parameters and what follows from them (tau_max, ...)")
    p.add_argument("scenario", nargs="?", default=None, help="take the parameters from this scenario")
    _set_args(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=lambda a: __import__("coordinator.params_cmd", fromlist=["run"]).run(a))

    p = sub.add_parser("router", help="a zenoh router for machines without zenohd (stand-in for docker's)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="a zenoh JSON5 config, e.g. a security set's router.json5 (passwords and ACL)")
    p.set_defaults(func=lambda a: __import__("coordinator.router", fromlist=["run"]).run(a))

    from coordinator import security as security_mod
    p = sub.add_parser("secure", help="credentials and access control for runs across hosts (docs/runtime.md)")
    security_mod.add_arguments(p)
    p.set_defaults(func=security_mod.run)

    p = sub.add_parser("schema", help="the wire contract: its channels, or one message's JSON Schema",
                       description="Without KEY: every channel of the contract (docs/contract.md). With KEY "
                                   "(a pattern like robot/{id}/state, or a key like platoon/robot/2/state): "
                                   "the JSON Schema of its message.")
    p.add_argument("key", nargs="?", default=None)
    p.add_argument("--write-doc", action="store_true", help="regenerate docs/contract.md from the code")
    p.set_defaults(func=lambda a: __import__("coordinator.schema_cmd", fromlist=["run"]).run(a))

    p = sub.add_parser("scenarios", help="list the bundled scenarios")
    p.set_defaults(func=lambda a: __import__("coordinator.scenarios", fromlist=["list_cmd"]).list_cmd(a))
    return parser


def main(argv: list[str] | None = None) -> int:
    from protocol.scenario import ScenarioError

    argv = sys.argv[1:] if argv is None else argv
    fast = argv and argv[0] in PROCESS_ROLES and not any(a in ("-h", "--help") for a in argv)
    parser = _role_parser(argv[0]) if fast else build_parser()
    args = parser.parse_args(argv[1:] if fast else argv)
    try:
        code = args.func(args)
    except (UserError, ScenarioError, BusOptionError, FileNotFoundError) as exc:
        print(f"platoon {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path given that cannot be used (a file where a folder goes, ...)
        if exc.filename is None:
            raise
        print(f"platoon {args.command}: error: cannot use `{exc.filename}`: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # recorder errors etc. that carry a one-line user message
        if type(exc).__name__ in ("RecordingError",):
            print(f"platoon {args.command}: error: {exc}", file=sys.stderr)
            return 2
        raise
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
