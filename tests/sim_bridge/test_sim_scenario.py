"""Scenarios: trapezoid pushes (world NED), shipped files, one-line errors, the take-off clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_bridge.scenario import Push, Scenario, ScenarioClock, ScenarioError


def test_trapezoid_ramps_inside_the_duration() -> None:
    push = Push(start_s=8.0, duration_s=2.0, force_n=(1.0, 0.0, 0.0), ramp_s=0.5)
    scenario = Scenario(name="t", pushes=(push,))
    expected = {7.9: 0.0, 8.0: 0.0, 8.25: 0.5, 8.5: 1.0, 9.0: 1.0, 9.5: 1.0, 9.75: 0.5, 10.0: 0.0, 10.1: 0.0}
    for t_s, weight in expected.items():
        force_n, torque_nm = scenario.force_at(t_s)
        assert force_n == pytest.approx([weight, 0.0, 0.0], abs=1e-12), t_s
        assert np.all(torque_nm == 0.0)
    assert scenario.force_at(None)[0] == pytest.approx([0.0, 0.0, 0.0])


def test_overlapping_pushes_add_and_torque_follows_the_same_profile() -> None:
    a = Push(start_s=0.0, duration_s=2.0, force_n=(1.0, 0.0, 0.0), torque_nm=(0.0, 0.0, 0.1))
    b = Push(start_s=1.0, duration_s=2.0, force_n=(0.0, 0.0, -0.5), ramp_s=1.0)
    scenario = Scenario(name="t", pushes=(a, b))
    force_n, torque_nm = scenario.force_at(1.5)
    assert force_n == pytest.approx([1.0, 0.0, -0.25])
    assert torque_nm == pytest.approx([0.0, 0.0, 0.1])
    assert scenario.end_s == 3.0


def test_shipped_scenarios_load_with_their_documented_shape() -> None:
    fig4 = Scenario.load("fig4")
    assert fig4.time_reference == "takeoff"
    forces = [p.force_n for p in fig4.pushes]
    assert forces[0][0] > 0 and forces[1][0] < 0  # +x push, then -x push
    assert {np.sign(f[2]) for f in forces[2:]} == {-1.0, 1.0}  # an upward (-z) and a downward (+z) pull
    gaps_s = [b.start_s - a.end_s for a, b in zip(fig4.pushes, fig4.pushes[1:])]
    assert min(gaps_s) >= 8.0
    assert fig4.pushes[0].start_s == 12.0  # after take-off, identification and calibration
    hover = Scenario.load("hover")
    assert hover.pushes == () and hover.end_s == 60.0
    push_x = Scenario.load("push_x")
    assert push_x.pushes == (Push(start_s=12.0, duration_s=2.0, force_n=(1.0, 0.0, 0.0), ramp_s=0.2),)


def test_load_accepts_a_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\ntime_reference = "start"\n[[push]]\nstart_s = 1\nduration_s = 1\nforce_n = [0, 1, 0]\n')
    scenario = Scenario.load(path)
    assert scenario.name == "mine" and scenario.time_reference == "start"
    assert scenario.force_at(1.5)[0] == pytest.approx([0.0, 1.0, 0.0])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('name = "x"\nwhen = "now"\n', "bad.toml: when: unknown key"),
        ('name = "x"\ntime_reference = "landing"\n', "bad.toml: time_reference: must be one of"),
        ('name = "x"\n[[push]]\nstart_s = 1\nduration_s = 1\n', "bad.toml: push[0].force_n: missing"),
        (
            'name = "x"\n[[push]]\nstart_s = 1\nduration_s = 1\nforce_n = [1, 0]\n',
            "bad.toml: push[0].force_n: expected a list of 3",
        ),
        (
            'name = "x"\n[[push]]\nstart_s = 1\nduration_s = 1\nforce_n = [1, 0, 0]\nramp_s = 0.8\n',
            "bad.toml: push[0].ramp_s: must be in 0..duration_s/2",
        ),
        (
            'name = "x"\n[[push]]\nstart_s = 1\nduration_s = 1\nforce_n = [1, 0, 0]\nforce = 2\n',
            "bad.toml: push[0].force: unknown key",
        ),
        (
            'name = "x"\n[[push]]\nstart_s = 1\nduration_s = -1\nforce_n = [1, 0, 0]\n',
            "bad.toml: push[0].duration_s: must be > 0",
        ),
        ("description = 'no name'\n", "bad.toml: name: expected a non-empty string"),
    ],
)
def test_bad_scenarios_raise_one_line_naming_the_key(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        Scenario.load(path)
    assert str(info.value).startswith(expected), str(info.value)
    assert "\n" not in str(info.value)


def test_unknown_name_is_a_one_line_error() -> None:
    with pytest.raises(ScenarioError, match=r"^scenario not found: .*config/scenarios/no_such\.toml$"):
        Scenario.load("no_such")


def test_takeoff_clock_starts_at_the_first_lift_off_after_arming() -> None:
    clock = ScenarioClock("takeoff")
    assert clock.update(1.0, armed=False, altitude_m=1.0) is None  # carried up by hand, not armed
    assert clock.update(2.0, armed=True, altitude_m=0.01) is None
    assert clock.update(3.0, armed=True, altitude_m=0.06) == 0.0
    assert clock.update(5.5, armed=False, altitude_m=0.0) == 2.5  # the origin is latched
    assert ScenarioClock("start").update(4.0, armed=False, altitude_m=0.0) == 4.0
