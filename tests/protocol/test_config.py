"""The daemon's configuration: file, environment and flags in that order of precedence, and a bad
file refused with the field, the value and why."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.config import RELOADABLE, ConfigError, DaemonConfig, load


def test_defaults_listen_on_loopback_only() -> None:
    config = load(None)
    assert config.zenoh.listen == ["tcp/127.0.0.1:7447"] and config.zenoh.mode == "peer"
    assert config.zenoh.multicast_scouting is False and config.period == pytest.approx(0.1)
    assert config.live.enabled is False and config.live.address.startswith("127.0.0.1:")


def test_file_then_environment_then_flags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "c.toml"
    path.write_text('robot_id = "from-file"\n[task]\nduration = 12\nlaw = "cubic"\n[arm]\nbackend = "can"\n'
                    '[arm.options]\nchannel = "can0"\n')
    config = load(path)
    assert (config.robot_id, config.task.duration, config.task.law) == ("from-file", 12.0, "cubic")
    assert config.arm.backend == "can" and config.arm.options == {"channel": "can0"}
    monkeypatch.setenv("CONTOUR_ROBOT_ID", "from-env")
    monkeypatch.setenv("CONTOUR_TASK__DURATION", "15")
    config = load(path)
    assert (config.robot_id, config.task.duration, config.task.law) == ("from-env", 15.0, "cubic")
    assert load(path, robot_id="from-flag").robot_id == "from-flag"


@pytest.mark.parametrize(("text", "where", "says"), [
    ('robot_id = "a b"', "robot_id", "String should match pattern"),
    ("rate_hz = 0", "rate_hz", "greater than 0.5"),
    ('[task]\nplan = "straight"', "task.plan", "'decomposed' or 'paper'"),
    ("[task]\ngoal_distance = [1.0, 0.5]", "task.goal_distance", "near < far"),
    ("[zenoh]\nlisten = 7447", "zenoh.listen", "valid list"),
    ('[live]\naddress = "0.0.0.0"', "live.address", "no HOST:PORT"),
    ('[live]\naddress = "example.org:8765"', "live.address", "no IP address"),
    ('[live]\nimage_format = "gif"', "live.image_format", "'jpeg' or 'png'"),
    ("[vision]\ncontrol_points = 3", "vision.control_points", "greater than or equal to 6"),
    ("[model]\nhand_eye = [[1, 0], [0, 1]]", "model.hand_eye", "4x4"),
    ("[sim]\nspeed = -1", "sim.speed", "greater than or equal to 0"),
    ('[sim]\n[arm]\nbackend = "can"', "", "must be 'pybullet'"),
    ("colour = 3", "colour", "Extra inputs are not permitted"),
    ("[task\nduration = 3", "", "not valid TOML"),
])
def test_a_bad_file_is_refused_naming_field_value_and_why(tmp_path: Path, text: str, where: str, says: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as err:
        load(path)
    message = str(err.value)
    assert message.startswith(str(path)) and where in message and says in message, message


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load(tmp_path / "nope.toml")


def test_reloadable_sections_exist() -> None:
    assert set(RELOADABLE) <= set(DaemonConfig.model_fields)


def test_the_example_configuration_in_deploy_is_valid() -> None:
    config = load(Path(__file__).parents[2] / "deploy" / "contourd.toml")
    assert (config.frame_grabber.backend, config.arm.backend) == ("vme", "can")
    assert config.zenoh.listen == ["tcp/127.0.0.1:7447"]


def test_the_example_configuration_is_written_from_the_schema_and_loads_back_to_its_defaults() -> None:
    from protocol.config_example import SITE, SKIPPED, example_toml

    path = Path(__file__).parents[2] / "deploy" / "contourd.toml"
    text = path.read_text()
    assert text == example_toml(), "deploy/contourd.toml is stale: python -m protocol.config_example > it"
    expected = DaemonConfig.model_construct().model_dump(mode="json")
    for key, value in SITE.items():
        expected[key] = {**expected[key], **value} if isinstance(value, dict) else value
    loaded = load(path).model_dump(mode="json")
    assert {k: v for k, v in loaded.items() if k not in SKIPPED} == {k: v for k, v in expected.items()
                                                                      if k not in SKIPPED}
    for name, field in DaemonConfig.model_fields.items():  # every key is in the file, set or commented out
        if name in SKIPPED:
            continue
        inner = getattr(DaemonConfig.model_construct(), name)
        keys = type(inner).model_fields if hasattr(type(inner), "model_fields") else {name: field}
        for key in keys:
            assert f"{key} = " in text or f"[{key}]" in text or f"[{name}.{key}]" in text, (name, key)
