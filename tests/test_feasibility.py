"""Feasible tasks: the reach check, the ``check-task`` command, the rotating target of ``tumbling``,
and every shipped scenario's target within the arm's reach along the DSC's and computed torque's runs."""

from __future__ import annotations

import numpy as np
import pytest

from ffarm.cli import main
from ffarm.environments.registration import load_scenario, scenario_names
from ffarm.physics.plant import PRESETS
from ffarm.scoring.feasibility import check_scenario
from ffarm.tasks.feasibility import ReachLimits, reach_margin
from ffarm.tasks.trajectories import Circle, Rotating, make_trajectory

ROBOT = PRESETS["true"].robot  # b0 = a_i = b_i = 0.5 m: reach 2 m, inner radius 0
# Today's tumbling before issue 14: the circle fixed in space while the base turns by about pi in 11 s.
INFEASIBLE_TUMBLING = """description = "stress case: infeasible"
[env]
trajectory = { kind = "circle", center = [0.0, 1.6], radius = 0.3, omega = 1.0 }
initial_config = [0.0, 0.0, 0.0, -2.0, 2.0]
base_spin = 0.2
"""


def test_reach_margin_against_hand_geometry():
    # Base at (1, 2) turned by th0: the shoulder is r0 + b0 (cos(th0 + pi/2), sin(th0 + pi/2)).
    th0 = 0.7
    shoulder = np.array([1.0, 2.0]) + 0.5 * np.array([np.cos(th0 + np.pi / 2), np.sin(th0 + np.pi / 2)])
    distances = np.array([1.0, 1.95, 0.07, 1.89])
    direction = np.array([np.cos(0.3), np.sin(0.3)])
    g = np.tile([1.0, 2.0, th0, 0.4, -1.1], (4, 1))  # the joint angles do not move the shoulder
    result = reach_margin(ROBOT, g, shoulder + distances[:, None] * direction, np.arange(4) * 0.5)
    np.testing.assert_allclose(result.distance, distances, atol=1e-12)
    np.testing.assert_allclose(result.margin, [0.9, -0.05, -0.03, 0.01], atol=1e-12)  # limits 0.1 and 1.9 m
    assert result.worst == pytest.approx(-0.05) and result.worst_time == 0.5 and not result.feasible
    assert result.outside_span == (0.5, 1.0) and result.outside_time == pytest.approx(1.0)


def test_limits_follow_the_episode_geometry():
    robot = ROBOT.__class__(**{**ROBOT.__dict__, "a1": 0.6, "b2": 0.3})  # l1 = 1.1, l2 = 0.8
    limits = ReachLimits.of(robot)
    assert limits.outer == pytest.approx(0.95 * 1.9) and limits.inner == pytest.approx(0.3 + 0.05 * 1.9)
    with pytest.raises(ValueError, match="outer_fraction must be a number in"):
        ReachLimits.of(robot, outer_fraction=1.5)


def test_reach_margin_refuses_bad_shapes_and_non_finite_states():
    with pytest.raises(ValueError, match=r"g must have shape \(2, 5\)"):
        reach_margin(ROBOT, np.zeros((2, 4)), np.zeros((2, 2)), np.arange(2.0))
    with pytest.raises(ValueError, match="must be finite"):
        reach_margin(ROBOT, np.full((2, 5), np.nan), np.zeros((2, 2)), np.arange(2.0))


def test_rotating_target_derivatives_and_frame():
    path = Circle((0.0, 1.6), 0.3, 1.0)
    traj = make_trajectory(
        {
            "kind": "rotating",
            "pivot": [0.1, -0.2],
            "rate": 0.4,
            "phase": 0.3,
            "path": {"kind": "circle", "center": [0.0, 1.6], "radius": 0.3, "omega": 1.0},
        }
    )
    t = np.linspace(0.0, 10.0, 200001)
    pos, vel, acc = traj(t)
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(pos, h, axis=0)[2:-2], vel[2:-2], atol=1e-8)
    np.testing.assert_allclose(np.gradient(vel, h, axis=0)[2:-2], acc[2:-2], atol=1e-8)
    # The distance to the pivot is the path's: a rigid turn.
    np.testing.assert_allclose(
        np.linalg.norm(pos - [0.1, -0.2], axis=1), np.linalg.norm(path(t)[0] - [0.1, -0.2], axis=1), atol=1e-12
    )
    still = Rotating(path, (0.1, -0.2), 0.0)(t[:50])
    for a, b in zip(still, path(t[:50])):
        np.testing.assert_allclose(a, b, atol=1e-15)
    with pytest.raises(ValueError, match="not another rotating one"):
        Rotating(traj)
    with pytest.raises(ValueError, match="trajectory rate must be a finite number"):
        Rotating(path, rate=float("nan"))


@pytest.mark.parametrize("name", scenario_names())
def test_every_suite_scenario_is_feasible(name):
    # uncertain (and no-velocity, realistic) was not, before issue 14 moved its circle to centre (0, 1.35), radius
    # 0.25: +-20% on the geometry made the reach as short as 1.6 m while the paper's circle took the target to
    # 1.77 m from the shoulder (seeds 19, 25, 28, 29 of 0-49 beyond the reach itself).
    checks = check_scenario(load_scenario(name))
    # 2 policies x 5 seeds on a randomized scenario (every ranked one); on positions only, dsc-observer stands in
    # for both; the paper's exact case is one episode per policy.
    assert len(checks) == {"paper": 2, "no-velocity": 5}.get(name, 10)
    bad = [c.describe() for c in checks if not c.feasible]
    assert not bad, bad


def test_todays_tumbling_is_detected_as_infeasible(tmp_path):
    spec = tmp_path / "tumbling-infeasible.toml"
    spec.write_text(INFEASIBLE_TUMBLING)
    checks = check_scenario(load_scenario(spec))
    for check in checks:
        assert not check.feasible and check.result.worst < -0.3  # 2.2 m and more from the shoulder
        assert check.result.outside_span[0] > 5.0  # reachable until the base has turned
    assert main(["check-task", str(spec)]) == 1


def test_check_task_command(capsys):
    assert main(["check-task", "tumbling"]) == 0
    out = capsys.readouterr().out
    assert "tumbling: feasible; worst margin +" in out and out.count("ok ") == 10  # 2 policies x seeds 0-4
    assert main(["check-task", "no-such-scenario"]) == 2
    assert "unknown scenario 'no-such-scenario'" in capsys.readouterr().err
    assert main(["check-task", "paper", "--seeds", "x"]) == 2
    assert main(["check-task", "paper", "--policies", "nope"]) == 2
