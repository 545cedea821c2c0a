"""Scenario configuration: defaults, TOML loading, clear errors for bad files."""

import pytest

from tools.sim.scenario import ConfigError, Scenario, load_scenario


def test_defaults_are_the_default_scenario():
    s = Scenario()
    assert (s.camera.width, s.camera.height, s.camera.hfov_deg) == (1280, 720, 60.0)
    assert (s.runway.length_m, s.runway.width_m) == (3000.0, 45.0)
    assert s.approach.start_distance_m == 4000.0 and s.approach.ground_speed_mps == 70.0
    assert s.approach.glide_slope_deg == 3.0
    assert s.imu.grade == "tactical" and s.imu.rate_hz == 200.0 and s.camera.rate_hz == 20.0
    assert s.camera.lever_arm_m == (2.0, 0.0, 0.5) and s.camera.mount_pitch_deg == -4.0


def test_load_toml(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("""
seed = 7
[approach]
start_distance_m = 3000.0
lateral_offset_m = 20
[imu]
grade = "industrial"
[camera]
distortion = [-0.1, 0.02, 0.0, 0.0, 0.0]
[earth]
latitude_deg = 47.5
earth_rotation = true
""")
    s = load_scenario(path)
    assert s.seed == 7 and s.approach.lateral_offset_m == 20.0
    assert s.imu.grade == "industrial" and s.camera.distortion[0] == -0.1
    assert s.earth.earth_rotation and s.duration_s == pytest.approx(3000.0 / 70.0)


@pytest.mark.parametrize(("text", "match"), [
    ("[approach]\nspeed = 3", "unknown key.*'speed'.*\\[approach\\]"),
    ("[imu]\ngrade = 'military'", "imu.grade.*unknown grade"),
    ("[camera]\nlever_arm_m = [1, 2]", "camera.lever_arm_m.*3 values"),
    ("[approach]\nground_speed_mps = 'fast'", "approach.ground_speed_mps.*number"),
    ("[approach]\nground_speed_mps = -5.0", "ground_speed_mps.*positive"),
    ("[earth]\nearth_rotation = true", "earth_rotation.*latitude"),
    ("seed = 1.5", "seed.*integer"),
    ("approach = 3", "approach.*table"),
    ("[approach\n", "not valid TOML"),
])
def test_bad_files_name_the_problem(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_scenario(path)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")
