"""The wire contract and the scenario schema reject bad input with a message naming it."""
from __future__ import annotations

import math

import msgspec
import pytest

from platoon_sim.coordinator.cli import main
from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.keys import Keys
from platoon_sim.protocol.wire.messages import Cmd, Pose, RobotTruth, Sensors, Truth, WheelTruth
from platoon_sim.protocol.scenario.params import RobotParams, derived
from platoon_sim.protocol.scenario.spec import ScenarioError, from_dict
from platoon_sim.protocol.scenario.load import apply_overrides, load, parse_value


def test_roundtrip_every_field_survives():
    wheel = WheelTruth(side="right", angle=1.0, rate=2.0, torque=0.1, force_long=0.5, force_lat=-0.1,
                       normal=5.0, slip_speed=0.0, slipping=False)
    msg = Truth(step=3, t=0.03, robots=[RobotTruth(id=1, x=1, y=2, phi=0.1, v=0.3, omega=0.0,
                                                   wheels=[wheel, wheel])])
    assert codec.decode(codec.encode(msg), Truth) == msg


@pytest.mark.parametrize("payload, field", [
    (b'{"step": 1, "t": 0.1, "tau_r": "x", "tau_l": 0}', "tau_r"),
    (b'{"step": 1, "t": 0.1, "tau_l": 0}', "tau_r"),
    (b'{"step": 1, "t": 0.1, "tau_r": null, "tau_l": 0}', "tau_r"),
    (b'{"step": 1, "t": 0.1, "tau_r": 1e999, "tau_l": 0}', "tau_r"),
])
def test_bad_cmd_is_rejected_naming_the_field(payload, field):
    with pytest.raises(codec.Rejected, match=field):
        codec.decode(payload, Cmd)


def test_nan_and_garbage_rejected():
    with pytest.raises(codec.Rejected):
        codec.decode(b'{"step": 1, "t": NaN, "x": 0, "y": 0, "phi": 0, "v": 0, "omega": 0}', Pose)
    with pytest.raises(codec.Rejected):
        codec.decode(b"\x00\xffnot json", Sensors)
    # a NaN built in Python (msgspec.convert path) is caught by the struct itself
    with pytest.raises(msgspec.ValidationError, match="tau_l"):
        msgspec.convert({"step": 1, "t": 0.0, "tau_r": 0.0, "tau_l": math.nan}, Cmd)


def test_keys_and_ids():
    k = Keys("ns1")
    assert k.pose(3) == "ns1/robot/3/pose"
    assert Keys.robot_id("ns1/robot/12/cmd") == 12
    assert Keys.robot_id("ns1/world/truth") is None
    assert k.relative("ns1/world/truth") == "world/truth"


def test_params_match_the_paper_and_design():
    p = RobotParams()
    d = derived(p, 0.24)
    assert d["tau_max"] == pytest.approx(0.0920, abs=5e-4)
    assert d["wheel_accel_at_tau_max"] == pytest.approx(40.85, abs=0.1)
    # Eq. 2 inverted at tau_max gives mu N back
    assert p.tau_max(0.24) * p.traction_per_torque == pytest.approx(0.24 * p.normal_load)


def test_unknown_set_key_lists_valid_keys():
    with pytest.raises(ScenarioError) as err:
        apply_overrides({}, ["limiter.safty=0.8"])
    assert "limiter.safty" in str(err.value) and "safety" in str(err.value)
    with pytest.raises(ScenarioError, match="not a section"):
        apply_overrides({}, ["nosuch.key=1"])


def test_bad_values_name_the_key():
    with pytest.raises(ScenarioError, match="limiter.safety"):
        from_dict(apply_overrides({}, ["limiter.safety=\"high\""]))
    with pytest.raises(ScenarioError, match="safety"):
        from_dict(apply_overrides({}, ["limiter.safety=7"]))
    with pytest.raises(ScenarioError, match="start"):
        from_dict({"robots": {"count": 2, "start": [[0, 0, 0]]}})


def test_parse_value_types():
    assert parse_value("0.8") == 0.8
    assert parse_value("false") is False
    assert parse_value("[1, 2]") == [1, 2]
    assert parse_value("lockstep") == "lockstep"


def test_broken_scenario_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[limiter\nsafety = 1")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(bad)
    typo = tmp_path / "typo.toml"
    typo.write_text("[limiter]\nsafty = 1\n")
    with pytest.raises(ScenarioError, match="limiter.safty"):
        load(typo)


def test_cli_reports_user_errors_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim]\nduration = -1\n")
    assert main(["params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "duration" in err and "Traceback" not in err
    assert main(["params", "--set", "limiter.bogus=1"]) == 2
    assert "limiter.bogus" in capsys.readouterr().err


def test_params_json(capsys):
    import json
    assert main(["params", "--json", "--set", "limiter.safety=0.8"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["derived"]["tau_limit"] == pytest.approx(0.8 * out["derived"]["tau_max"])


def test_robot_side_motor_model_matches_the_worlds():
    """The robot's estimator and the world must agree on what the motor delivers."""
    import numpy as np

    from platoon_sim.world.motor import envelope_torque

    p = RobotParams()
    rng = np.random.default_rng(4)
    tau = rng.uniform(-0.3, 0.3, 500)
    rate = rng.uniform(-45, 45, 500)
    world = envelope_torque(tau, rate, p.motor_peak_torque, p.motor_stall_torque, p.motor_no_load_speed)
    robot = [p.motor_torque(t, w) for t, w in zip(tau, rate)]
    assert np.allclose(world, robot, rtol=0, atol=1e-15)
