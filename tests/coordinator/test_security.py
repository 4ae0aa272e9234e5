"""`--secure`: zenoh's own passwords and access control keep outsiders and impostors out.

Real runs on loopback: a fresh-credential run is the reference; a run with a set made by
`platoon secure init` is attacked while it steps by a client without a credential, by a
peer without one, and by a client holding robot 1's credential that forges robot 2's
state and sensors, the world's truth and `stop`/`pause` on `sim/control`. The attacked
run must finish, with exit 0, the same truth byte for byte, and nothing forged recorded.
"""
from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import threading

import msgspec
import pytest
import zenoh

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.runtime.options import BusOptions
from platoon_sim.protocol.wire.messages import Control, RobotTruth, Truth
from tests.helpers.processes import ROOT, free_port, platoon_cmd, run_platoon, wait_for
from tests.helpers.runs import Run, read_mcap
from tests.helpers.attackers import attacker_session, forged_state

pytestmark = pytest.mark.integration

STEPS = "sim.duration=3"


def _bare(endpoint: str, mode: str) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return conf


def _truths(path, ns) -> list[bytes]:
    return [p for _, _, p in read_mcap(path)[f"{ns}/world/truth"]]


def test_a_secure_run_cannot_be_affected_by_outsiders_or_a_robot_impostor(tmp_path):
    # reference: `--secure` with fresh credentials, in a temporary folder removed at the end
    clean = Run(tmp_path, "paper-platoon", STEPS, seed=4, name="clean", extra=("--secure",))
    code, clean_result, err = clean.wait()
    assert code == 0, err
    fresh = re.search(r"credentials in\s+(\S+?)\)", err)
    assert fresh and "platoon-secure-" in fresh.group(1), err
    assert not os.path.exists(fresh.group(1)), "the run's fresh credentials must be removed at the end"

    folder = tmp_path / "set"
    done = run_platoon("secure", "init", str(folder), "--robots", "3")
    assert done.returncode == 0, done.stderr
    # robot 3 is started by the test (with its own credential) once every attacker is in
    # place: the run cannot start its clock before that, however slow the machine
    run = Run(tmp_path, "paper-platoon", STEPS, seed=4, name="attacked",
              extra=("--secure", str(folder), "--external-robot", "3"))
    ns, ep = run.namespace, run.endpoint

    # an observer's credential may read
    observer = attacker_session(ep, ns, folder, "observer")
    seen_truth = []
    observer.declare_subscriber(f"{ns}/world/truth", lambda s: seen_truth.append(1))

    # no credential, client mode: the router refuses the session outright
    with pytest.raises(zenoh.ZError):
        zenoh.open(_bare(ep, "client"))
    # no credential, peer mode: it opens, but no link is ever made, so it gets and moves nothing
    # (listeners are sessions of their own: a session hears its own puts locally)
    outsider, outsider_ear = zenoh.open(_bare(ep, "peer")), zenoh.open(_bare(ep, "peer"))
    outsider_got = []
    outsider_ear.declare_subscriber(f"{ns}/**", lambda s: outsider_got.append(str(s.key_expr)))

    # robot 1's credential: it may read robot 1's sensors, but not publish anyone else's keys
    impostor, impostor_ear = attacker_session(ep, ns, folder, "robot-1"), attacker_session(ep, ns, folder, "robot-1")
    impostor_all = []
    impostor_ear.declare_subscriber(f"{ns}/**", lambda s: impostor_all.append(str(s.key_expr)))
    forged = {"state": 0, "control": 0}
    newest = [0]  # the newest step the impostor saw

    def forge_states(step: int) -> None:  # as robot 2, with full torque, for this step and the next
        for k in (step, step + 1):
            impostor.put(f"{ns}/robot/2/state", forged_state(k))
            forged["state"] += 1

    def on_sensors(sample: zenoh.Sample) -> None:  # answer each step first
        newest[0] = msgspec.json.decode(sample.payload.to_bytes())["step"]
        forge_states(newest[0])

    own_sensors = []
    impostor.declare_subscriber(f"{ns}/robot/1/sensors", lambda s: (own_sensors.append(1), on_sensors(s)))
    fake_truth = codec.encode(Truth(step=5, t=0.05, robots=[RobotTruth(id=1, x=9.0, y=9.0, phi=0.0, v=0.0,
                                                                       omega=0.0, wheels=[])]))
    stop_forging = threading.Event()

    def forge() -> None:
        while not stop_forging.wait(0.02):
            # also around the newest step seen: the steps whose sensors the impostor missed
            # (a run of 300 steps can be over in under a second) are attacked too
            forge_states(newest[0])
            for who in (impostor, outsider, observer):
                for command in ("pause", "stop"):
                    who.put(f"{ns}/sim/control", codec.encode(Control(command=command, t=0.0)))
                    forged["control"] += 1
            for who in (impostor, outsider):
                who.put(f"{ns}/robot/2/sensors", b'{"step": 3, "t": 0.03, "wheel_angle_r": 1, "wheel_angle_l": 1}')
                who.put(f"{ns}/world/truth", fake_truth)

    forger = threading.Thread(target=forge, daemon=True)
    forger.start()
    robot3 = subprocess.Popen(platoon_cmd("robot", "--id", "3", "--connect", ep, "--namespace", ns,
                                          "--secure", str(folder)),
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert wait_for(lambda: any(r.ok for r in observer.liveliness().get(f"{ns}/ready/coordinator/0",
                                                                             timeout=0.2)), timeout=60)
        code, result, err = run.wait(timeout=120)
        robot3_log, _ = robot3.communicate(timeout=30)
    finally:
        stop_forging.set()
        forger.join(5)
        if robot3.poll() is None:
            robot3.kill()
        for s in (impostor, impostor_ear, outsider, outsider_ear, observer):
            s.close()
    assert code == 0, err
    assert robot3.returncode == 0, robot3_log
    assert result["complete"] and result["rejected"] == {}, "forgeries must not even reach a process"
    assert forged["state"] > 50 and forged["control"] > 50, forged
    assert own_sensors, "robot 1's credential may read robot 1's sensors"
    assert not impostor_all, f"robot 1's credential may not subscribe to everything: {impostor_all[:3]}"
    assert not outsider_got, "a client without a credential got messages"
    assert seen_truth, "the observer's credential may read the truth"

    assert _truths(run.mcap, ns) == _truths(clean.mcap, clean.namespace), "the attack changed the physics"
    topics = read_mcap(run.mcap)
    controls = [json.loads(p)["command"] for _, _, p in topics[f"{ns}/sim/control"]]
    assert controls.count("pause") == 0 and controls.count("stop") <= 1, controls
    clean_topics = read_mcap(clean.mcap)
    for rid in (1, 2, 3):  # every state and sensor recorded is the real robot's and world's
        mine = [p for _, _, p in topics[f"{ns}/robot/{rid}/state"]]
        assert mine == [p for _, _, p in clean_topics[f"{clean.namespace}/robot/{rid}/state"]]
        assert len(topics[f"{ns}/robot/{rid}/sensors"]) == len(clean_topics[f"{clean.namespace}/robot/{rid}/sensors"])
    assert clean_result["steps"] == result["steps"] == 300


def test_secure_init_writes_a_usable_set_and_a_run_uses_it_over_tls(tmp_path):
    folder = tmp_path / "set"
    done = run_platoon("secure", "init", str(folder), "--robots", "2", "--tls", "localhost")
    assert done.returncode == 0, done.stderr
    names = {"coordinator", "world", "recorder", "observer", "robot-1", "robot-2"}
    assert {p.stem for p in folder.glob("*.json")} == names | {"set"}
    for p in [*folder.glob("*.json"), folder / "passwords.txt"]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, f"{p.name} must be private"
    users = dict(line.split(":", 1) for line in (folder / "passwords.txt").read_text().split())
    assert set(users) == names and len(set(users.values())) == len(names)
    for who in names:
        cred = json.loads((folder / f"{who}.json").read_text())["transport"]["auth"]["usrpwd"]
        assert (cred["user"], cred["password"]) == (who, users[who])
    assert not (folder / "tls" / "ca-key.pem").exists(), "the CA key must not be kept"
    conf = zenoh.Config.from_file(str(folder / "router.json5"))  # zenoh itself accepts the router config
    assert conf.get_json("access_control/enabled") == "true"
    # a zenohd given this file loses no more than the coordinator's router (docs/runtime.md)
    assert conf.get_json("transport/shared_memory/enabled") == "false"
    assert int(conf.get_json("transport/link/tx/queue/congestion_control/drop/wait_before_drop")) >= 1_000_000
    assert conf.get_json("transport/link/tls/listen_certificate"), "the TLS settings are kept beside them"
    again = run_platoon("secure", "init", str(folder), "--robots", "5")
    assert again.returncode == 0 and "kept" in again.stdout
    assert json.loads((folder / "set.json").read_text())["robots"] == 2, "an existing set is kept"

    port = free_port()
    tls = f"tls/localhost:{port}"
    run = Run(tmp_path, "paper-platoon", "sim.duration=1", "robots.count=2", name="tls",
              extra=("--secure", str(folder), "--listen", tls))
    ns = run.namespace
    observer = attacker_session(tls, ns, folder, "observer")  # credential and CA from the set, over TLS
    try:
        seen = wait_for(lambda: any(r.ok for r in observer.liveliness().get(f"{ns}/alive/**", timeout=0.2)), 30)
        assert seen, "the observer's credential did not get in over TLS"
        # the listener speaks TLS only: plain TCP with a valid credential does not get in
        plain = BusOptions(connect=[f"tcp/127.0.0.1:{port}"], namespace=ns, secure=str(folder))
        conf = plain.zenoh_config("observer")
        conf.insert_json5("connect/timeout_ms", "0")
        with pytest.raises(zenoh.ZError):
            zenoh.open(conf)
    finally:
        observer.close()
    code, result, err = run.wait(timeout=120)
    assert code == 0, err
    assert result["complete"] and result["steps"] == 100
    assert len(_truths(run.mcap, ns)) == 101


def test_secure_mistakes_are_one_line_and_exit_2(tmp_path):
    folder = tmp_path / "set"
    assert run_platoon("secure", "init", str(folder), "--robots", "2").returncode == 0
    cases = [
        (("run", "paper-platoon", "--attach", "--secure"), "--secure DIR"),
        (("run", "paper-platoon", "--secure", str(folder), "--no-record"), "--robots 3"),
        (("run", "paper-platoon", "--secure", str(tmp_path)), "not a security set"),
        (("secure", "init", str(tmp_path / "x"), "--namespace", "a/*"), "--namespace"),
        (("robot", "--id", "3", "--secure", str(folder), "--connect", f"tcp/127.0.0.1:{free_port()}"),
         "no credential for robot-3"),
    ]
    for args, needle in cases:
        done = run_platoon(*args, timeout=30)
        out = done.stderr.strip()
        assert done.returncode == 2, (args, done.stdout, out)
        assert needle in out and "Traceback" not in out, (args, out)
