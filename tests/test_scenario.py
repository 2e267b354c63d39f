"""Scenario files fail at load with a message that names the key."""

import pytest

from terranav_jax.env import ScenarioError, load_scenario, make_env


def _write(tmp_path, text):
    path = tmp_path / "custom.yaml"
    path.write_text(text)
    return path


def test_custom_yaml_loads(tmp_path):
    sc = load_scenario(_write(tmp_path, "pits: {count: [1, 2], radius: [1.0, 1.5], depth: [0.5, 0.8]}\n"))
    assert sc.pits.count == (1, 2) and sc.name == "custom"


@pytest.mark.parametrize(
    "text, key",
    [
        ("pitts: {count: [1, 2]}\n", "pitts"),
        ("pits: {count: [1, 2], radiuss: [1, 2]}\n", "pits.radiuss"),
        ("pits: {count: one}\n", "pits.count"),
        ("max_steps: 12.5\n", "max_steps"),
        ("pits: {count: [3, 1]}\n", "pits.count"),
        ("start_goal: {distance: [15, 60]}\n", "start_goal.distance"),
        ("boxes: {count: [0, 9]}\n", "boxes.count"),
        ("pits: {count: [1, 1], depth: [0.5, 3.0]}\n", "pits.depth"),
        ("start_goal: {mode: spiral}\n", "start_goal.mode"),
        ("roughness: 3\n", "roughness"),
    ],
)
def test_bad_scenario_names_the_key(tmp_path, text, key):
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario(_write(tmp_path, text))


def test_unknown_scenario_name_and_bad_override():
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario("no_such_scene")
    with pytest.raises(ScenarioError, match="max_steps"):
        make_env("flat_open", overrides={"max_steps": -3})
    env = make_env("flat_open", overrides={"max_steps": 50})
    assert int(env.nominal_params.max_steps) == 50
