"""Bad scenario input: errors name the file, the key and the valid choices."""

from __future__ import annotations

import pytest

from scenes.scenario import ScenarioError, load_scenario

BASE = """
robot = "talos"
duration = 0.5

[[push]]
link = "torso_2_link"
force = [0.0, 10.0, 0.0]
start = 0.1
"""


def _write(tmp_path, text, name="bad.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _error(tmp_path, text) -> str:
    p = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert str(p) in msg
    return msg


def test_valid_base_scenario_loads(tmp_path):
    sc = load_scenario(_write(tmp_path, BASE))
    assert sc.duration == 0.5 and sc.pushes[0].link == "torso_2_link"


def test_malformed_toml_names_the_file(tmp_path):
    msg = _error(tmp_path, 'robot = "talos\nduration = ')
    assert "malformed TOML" in msg


def test_unknown_top_level_key_lists_valid_keys(tmp_path):
    msg = _error(tmp_path, "speed = 3\n" + BASE)
    assert "'speed'" in msg and "valid choices" in msg and "duration" in msg


def test_unknown_nested_key_names_its_table(tmp_path):
    msg = _error(tmp_path, BASE.replace("start = 0.1", "start = 0.1\nforse = 1"))
    assert "push[0].forse" in msg and "profile" in msg


def test_unknown_link_lists_the_robot_links(tmp_path):
    msg = _error(tmp_path, BASE.replace("torso_2_link", "torso_9_link"))
    assert "push[0].link" in msg and "torso_9_link" in msg and "arm_left_4_link" in msg


def test_unknown_robot_lists_choices(tmp_path):
    msg = _error(tmp_path, BASE.replace('"talos"', '"atlas"'))
    assert "'robot'" in msg and "talos" in msg and "g1" in msg


def test_negative_duration_is_rejected(tmp_path):
    msg = _error(tmp_path, BASE.replace("duration = 0.5", "duration = -1.0"))
    assert "'duration'" in msg and "> 0" in msg


def test_unknown_profile_and_mode_list_choices(tmp_path):
    msg = _error(tmp_path, BASE.replace("start = 0.1", 'start = 0.1\nprofile = "sine"'))
    assert "push[0].profile" in msg and "half_sine" in msg
    msg = _error(tmp_path, 'mode = "flying"\n' + BASE)
    assert "'mode'" in msg and "floating" in msg


def test_unknown_estimator_setting_lists_fields(tmp_path):
    msg = _error(tmp_path, BASE + "\n[estimator]\nobserver_gian = 3\n")
    assert "estimator.observer_gian" in msg and "observer_gain" in msg


def test_missing_file_lists_shipped_scenarios(tmp_path):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(tmp_path / "nope.toml")
    assert "push_torso" in str(exc.value)
