"""The spatial scenario suite: its targets, the per-episode spread, the tumbling start, the payload capture,
the scenario files and ``ffarm check-task`` on them (issue 28, item 4)."""

from __future__ import annotations

import dataclasses
import inspect
import re

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

import ffarm  # noqa: F401  (registers the ids)
from ffarm.cli import main
from ffarm.environments.registration import (
    SPATIAL_ARGUMENTS,
    load_scenario,
    register_all,
    scenario_names,
    spatial_scenario_names,
)
from ffarm.environments.spatial import FreeFloatingArm3DEnv
from ffarm.evaluation.spatial import spatial_rollout
from ffarm.physics.payload import Payload
from ffarm.physics.spatial.episode import capture, perturbed, with_payload
from ffarm.physics.spatial.kernels import pack_params
from ffarm.physics.spatial.params import inertia_matrix, spatial_preset
from ffarm.physics.spatial.plant import SpatialPlant
from ffarm.scoring.tracks import tracks_of
from ffarm.tasks.feasibility import shoulder_positions, spatial_reach_limits, spatial_reach_margin
from ffarm.tasks.spatial import Circle3D, Figure8_3D, Rotating3D, make_spatial_trajectory

SUITE = ("spatial-circle", "spatial-figure8", "spatial-payload", "spatial-tumbling", "spatial-uncertain")


@pytest.mark.parametrize(
    "trajectory",
    [
        Figure8_3D(center=(0.1, 0.2, 0.3), ax=0.2, ay=0.1, omega=0.7, axis1=(1.0, 1.0, 0.0), axis2=(0.0, 0.3, 1.0)),
        Rotating3D(Circle3D(radius=0.2, omega=0.9), pivot=(0.1, -0.2, 0.3), axis=(1.0, 2.0, 2.0), rate=0.4),
        Rotating3D(Figure8_3D(), pivot=(0.0, 0.0, 0.2), axis=(0.0, 1.0, 0.0), rate=-0.3),
    ],
)
def test_trajectory_derivatives_are_consistent(trajectory) -> None:
    t, h = np.linspace(0.0, 9.0, 13), 1e-5
    pos, vel, acc = trajectory(t)
    assert pos.shape == vel.shape == acc.shape == (13, 3)
    np.testing.assert_allclose((trajectory(t + h)[0] - trajectory(t - h)[0]) / (2 * h), vel, atol=1e-8)
    np.testing.assert_allclose((trajectory(t + h)[1] - trajectory(t - h)[1]) / (2 * h), acc, atol=1e-8)


def test_figure_eight_is_the_planar_one_in_its_plane_and_rotation_keeps_distances() -> None:
    from ffarm.tasks.trajectories import FigureEight

    eight = Figure8_3D(center=(0.6, 0.0, 1.0), ax=0.15, ay=0.15, omega=0.25)
    planar = FigureEight(center=(0.0, 0.0), ax=0.15, ay=0.15, omega=0.25)
    t = np.linspace(0.0, 25.0, 50)
    offset = eight(t)[0] - np.array(eight.center)
    np.testing.assert_allclose(offset @ np.array([eight.axis1, eight.axis2]).T, planar(t)[0], atol=1e-12)
    turning = Rotating3D(eight, pivot=(0.0, 0.0, 0.2), axis=(0.0, 1.0, 1.0), rate=0.3)
    pivot = np.array(turning.pivot)  # a rigid motion about the pivot: distances to it do not change
    np.testing.assert_allclose(
        np.linalg.norm(turning(t)[0] - pivot, axis=1), np.linalg.norm(eight(t)[0] - pivot, axis=1), atol=1e-12
    )


def test_trajectory_tables_and_their_errors() -> None:
    table = {"kind": "rotating", "rate": 0.1, "path": {"kind": "figure8", "center": [0.5, 0.0, 1.0]}}
    made = make_spatial_trajectory(table)
    assert isinstance(made, Rotating3D) and isinstance(made.path, Figure8_3D) and made.path.center == (0.5, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"trajectory must be a Circle3D, Figure8_3D, Rotating3D, one of"):
        make_spatial_trajectory({"kind": "spiral"})
    with pytest.raises(
        ValueError,
        match=r"trajectory 'figure8' takes \['ax', 'axis1', 'axis2', 'ay', 'center', 'omega'\], got \['radius'\]",
    ):
        make_spatial_trajectory({"kind": "figure8", "radius": 0.1})
    with pytest.raises(ValueError, match=r"path must be a circle or a figure8, not another rotating one"):
        make_spatial_trajectory({"kind": "rotating", "path": {"kind": "rotating"}})
    with pytest.raises(ValueError, match=r"Rotating3D.axis must be a non-zero direction"):
        Rotating3D(axis=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"Figure8_3D.omega must be a finite number"):
        Figure8_3D(omega=float("nan"))


def test_spread_scales_every_parameter_within_its_bounds() -> None:
    params = spatial_preset("true")
    spread = 0.2
    drawn = perturbed(params, spread, np.random.default_rng(10_000))
    assert drawn == perturbed(params, spread, np.random.default_rng(10_000))  # from the generator only
    assert drawn != perturbed(params, spread, np.random.default_rng(10_001))

    def ratios(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a, b = np.ravel(a), np.ravel(b)
        assert np.all(b[a == 0] == 0)  # a zero stays zero
        return b[a != 0] / a[a != 0]

    def second_moments(inertia: tuple[float, ...]) -> np.ndarray:
        tensor = inertia_matrix(inertia)
        return np.diag(0.5 * np.trace(tensor) * np.eye(3) - tensor)

    old, new = params.robot, drawn.robot
    found = [ratios(np.array([old.base_mass]), np.array([new.base_mass])), ratios(np.array(old.tip), np.array(new.tip))]
    for a, b in zip(old.links, new.links, strict=True):
        np.testing.assert_allclose(a.quat, b.quat, rtol=0, atol=1e-15)  # orientations are exact
        found += [ratios(np.array(x), np.array(y)) for x, y in ((a.pos, b.pos), (a.com, b.com), ([a.mass], [b.mass]))]
        found.append(ratios(second_moments(a.inertia), second_moments(b.inertia)))
    found.append(ratios(second_moments((*old.base_inertia, 0, 0, 0)), second_moments((*new.base_inertia, 0, 0, 0))))
    for name in ("k_tau", "L", "R", "k_e", "rotor_inertia"):
        found.append(ratios(np.array([getattr(params.motor, name)]), np.array([getattr(drawn.motor, name)])))
    factors = np.concatenate(found)
    assert factors.size == 60  # the non-zero parameters
    assert np.all(np.abs(factors - 1.0) <= spread) and np.std(factors) > 0.05
    assert drawn.motor.gear == params.motor.gear
    SpatialPlant(drawn)  # a valid robot: MuJoCo takes it (each link's inertia checked by SpatialLink)
    with pytest.raises(ValueError, match=r"spread must be a number in \[0, 1\)"):
        perturbed(params, 1.5, np.random.default_rng(0))


def test_env_draws_its_true_plant_per_episode_from_the_seed() -> None:
    env = FreeFloatingArm3DEnv(param_spread=0.2, joint_angle_noise=0.1, duration=0.05)
    first = env.reset(seed=10_002)[0]
    plant = env.plant.params
    again = env.reset(seed=10_002)[0]
    assert env.plant.params == plant and np.array_equal(first["joint_pos"], again["joint_pos"])
    env.reset(seed=10_003)
    assert env.plant.params != plant and env.nominal_params == spatial_preset("nominal")
    np.testing.assert_array_equal(env.batch.P[0], pack_params(env.plant.params))  # what the kernel steps
    assert FreeFloatingArm3DEnv(param_spread=0.0).reset(seed=1) and env.true_params == spatial_preset("true")


def test_tumbling_start_has_zero_linear_momentum_and_keeps_its_angular_momentum() -> None:
    spin = (0.0, 0.05, 0.02)
    env = FreeFloatingArm3DEnv(base_spin=spin, duration=1.0)
    obs, info = env.reset(seed=10_004)
    np.testing.assert_allclose(obs["base_ang_vel"], spin)
    np.testing.assert_allclose(obs["joint_vel"], 0.0)
    assert np.abs(info["momentum"][:3]).max() < 1e-12 and np.linalg.norm(info["momentum"][3:]) > 0.5
    start = info["momentum"]
    for _ in range(env.max_steps):
        obs, _, terminated, _, info = env.step(np.full(7, 0.05))
        assert not terminated
    np.testing.assert_allclose(info["momentum"], start, atol=1e-9)
    assert np.abs(obs["base_quat"][1:]).max() > 1e-3  # it turned


def test_capture_conserves_the_momentum_and_loses_energy() -> None:
    plant = SpatialPlant(spatial_preset("true"))
    rng = np.random.default_rng(10_005)
    s = plant.state(np.array((0.0, 0.6, 0.0, -1.5, 0.0, 0.6, 0.0)), qvel=rng.normal(0.0, 0.3, plant.nv))
    s[plant.nq + plant.nv :] = rng.normal(0.0, 1.0, plant.n)
    payload = Payload(mass=2.0, offset=0.08, radius=0.07)
    after = SpatialPlant(with_payload(plant.params, payload))
    s_after = capture(plant, after, s)
    assert after.total_mass == pytest.approx(plant.total_mass + 2.0)
    np.testing.assert_array_equal(s_after[: plant.nq], s[: plant.nq])  # positions do not jump
    np.testing.assert_array_equal(s_after[plant.nq + plant.nv :], s[plant.nq + plant.nv :])  # nor the currents
    for before_momentum, after_momentum in zip(plant.momentum(s), after.momentum(s_after), strict=True):
        np.testing.assert_allclose(after_momentum, before_momentum, rtol=1e-10, atol=1e-10)
    lost = plant.kinetic_energy(s) - after.kinetic_energy(s_after)
    assert 0.0 < lost < plant.kinetic_energy(s)
    # The payload sits where it is said to: the combined centre of mass of link 7 is on the flange's normal.
    tip = np.array(plant.params.robot.tip)
    link, last = plant.params.robot.links[-1], after.params.robot.links[-1]
    centre = (np.array(last.com) * last.mass - np.array(link.com) * link.mass) / payload.mass
    np.testing.assert_allclose(centre, tip * (1 + payload.offset / np.linalg.norm(tip)), atol=1e-12)
    assert with_payload(plant.params, Payload(0.0)) is plant.params


def test_env_grasps_the_payload_at_its_time_unknown_to_the_nominal_model() -> None:
    payload = {"capture_time": 0.3, "mass": [1.0, 3.0], "offset": [0.05, 0.1], "radius": 0.05}
    env = FreeFloatingArm3DEnv(payload=payload, duration=0.6)
    obs, info = env.reset(seed=10_006)
    before = env.plant.params
    assert env.payload is not None and 1.0 <= env.payload.mass <= 3.0
    momentum = []
    for k in range(env.max_steps):
        obs, _, terminated, _, info = env.step(np.full(7, 0.1))
        assert not terminated
        momentum.append(info["momentum"])
        if k == 29:  # steps 0..29 run before t = 0.3 s
            assert env.plant.params == before
    assert env.plant.params != before and env.plant.total_mass == pytest.approx(
        before.robot.total_mass + env.payload.mass
    )
    assert env.nominal_plant.params == spatial_preset("nominal")
    np.testing.assert_array_equal(env.batch.P[0], pack_params(env.plant.params))  # the kernel steps the payload
    np.testing.assert_allclose(np.array(momentum), 0.0, atol=1e-9)  # at rest before, conserved through the capture
    drawn = env.payload
    env.reset(seed=10_006)
    assert env.payload == drawn and env.plant.params == before  # the next episode starts without it


def test_bad_scenario_arguments_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"base_spin must be 3 angular rates in \[-10, 10\] rad/s"):
        FreeFloatingArm3DEnv(base_spin=(0.1, 0.2))
    with pytest.raises(ValueError, match=r"param_spread must be"):
        FreeFloatingArm3DEnv(param_spread=0.7)
    with pytest.raises(ValueError, match=r"payload needs capture_time \(s\) and mass \(kg\)"):
        FreeFloatingArm3DEnv(payload={"mass": 1.0})
    with pytest.raises(ValueError, match=r"trajectory must be a Circle3D"):
        FreeFloatingArm3DEnv(trajectory=3)


def test_spatial_arguments_are_the_constructor_s() -> None:
    signature = inspect.signature(FreeFloatingArm3DEnv.__init__).parameters
    assert set(SPATIAL_ARGUMENTS) == set(signature) - {"self", "render_mode"}


def test_suite_files_load_register_and_step() -> None:
    assert tuple(spatial_scenario_names()) == SUITE
    assert not set(SUITE) & set(scenario_names())  # the planar default suite is unchanged
    register_all()
    for name in SUITE:
        scenario = load_scenario(name)
        assert scenario.spatial and scenario.ranked and scenario.max_episode_steps == 2000
        env = gym.make(scenario.id)
        assert env.spec is not None and env.spec.max_episode_steps == 2000
        obs, _ = env.reset(seed=10_007)
        for _ in range(3):
            obs, _, terminated, truncated, _ = env.step(np.zeros(7, dtype=np.float32))
            assert not (terminated or truncated)
        assert isinstance(env.unwrapped, FreeFloatingArm3DEnv) and env.unwrapped.param_spread >= 0.05
        short = scenario.make(duration=0.5)
        assert short.spec is not None and short.spec.max_episode_steps == 50
    (track,) = tracks_of([load_scenario(name) for name in SUITE])
    assert track.name == "spatial" and track.scenarios == SUITE and track.reference == "dsc"


@pytest.mark.parametrize(
    "body, message",
    [
        (
            'track = "spatial"\n[env]\ninitial_config = [0.0]\n',
            r"bad.toml: \[env\].*initial_config.*allowed.*base_spin",
        ),
        (
            'track = "spatial"\n[env]\ntrajectory = { kind = "circle", radius = "big" }\n',
            r"bad.toml: Circle3D.radius must be a finite number",
        ),
        (
            '[[mixture.member]]\nweight = 1.0\nscenario = "spatial-circle"\n',
            r"scenario 'spatial-circle' is spatial; a mixture's members are planar",
        ),
        (
            'track = "spatial"\n[[mixture.member]]\nweight = 1.0\n',
            r"a spatial scenario \(track = 'spatial'\) has no \[mixture\]",
        ),
    ],
)
def test_bad_spatial_specs_are_refused_naming_the_key(tmp_path, body: str, message: str) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(body, encoding="utf-8")
    with pytest.raises(ValueError, match=message):
        load_scenario(spec)


def test_spatial_reach_against_hand_geometry() -> None:
    robot = spatial_preset("true").robot
    limits = spatial_reach_limits(robot)
    reach = 0.2045 + 0.2155 + 0.1845 + 0.2155 + 0.081 + 0.045  # link 2 to the flange, the iiwa straight
    assert limits.outer == pytest.approx(0.95 * reach) and limits.inner == pytest.approx(0.05 * reach)
    plant = SpatialPlant(spatial_preset("true"))
    s = plant.state(np.zeros(7), base_pos=np.array([0.1, -0.2, 0.3]), base_quat=np.array([0.9, 0.1, -0.3, 0.2]))
    qpos = s[: plant.nq]
    np.testing.assert_allclose(np.linalg.norm(plant.tip(s)[0] - shoulder_positions(robot, qpos[None])[0]), reach)
    qpos[7] = 0.8  # joint 1 turns the shoulder about its own axis: on the iiwa, link 2's origin is on it
    link2 = plant.load(qpos, np.zeros(plant.nv)).xpos[plant.model.body("link2").id]
    np.testing.assert_allclose(shoulder_positions(robot, qpos[None])[0], link2, atol=1e-12)
    shoulder = shoulder_positions(robot, qpos[None])[0]
    targets = shoulder + np.outer([0.5, 0.95 * reach + 0.01, 0.02], [0.0, 0.6, 0.8])
    result = spatial_reach_margin(robot, np.tile(qpos, (3, 1)), targets, np.arange(3) * 0.1)
    np.testing.assert_allclose(result.margin, [limits.outer - 0.5, -0.01, 0.02 - limits.inner], atol=1e-12)
    assert not result.feasible and result.worst_time == pytest.approx(0.2) and result.outside_span == (0.1, 0.2)


@pytest.mark.parametrize("name", SUITE)
def test_every_spatial_scenario_passes_check_task(name: str, capsys) -> None:
    """Seed 0 here (the DSC's and computed torque's 20-s runs); the documented seeds are in docs/scenarios.md."""
    assert main(["check-task", name, "--seeds", "0"]) == 0
    out = capsys.readouterr().out
    assert out.count("ok  ") == 2 and f"{name}: feasible" in out and "peak joint rate" in out


def test_an_unreachable_target_fails_check_task(tmp_path, capsys) -> None:
    spec = tmp_path / "far.toml"
    spec.write_text(
        'track = "spatial"\n[env]\nduration = 1.0\n'
        'trajectory = { kind = "circle", center = [1.6, 0.0, 1.0], radius = 0.1, omega = 0.5 }\n',
        encoding="utf-8",
    )
    assert main(["check-task", str(spec), "--policies", "dsc"]) == 1
    out = capsys.readouterr().out
    assert (
        "FAIL dsc, seed 0: worst margin -" in out
        and "outside for 1.0" in out
        and "far: INFEASIBLE on 1 of 1 runs" in out
    )
    assert main(["check-task", str(spec), "--policies", "dsc-observer"]) == 2
    assert "have no spatial controller; a spatial scenario takes" in capsys.readouterr().err


def test_check_task_without_the_spatial_extra_is_a_usage_error(monkeypatch, capsys) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ffarm.environments.spatial", None)  # as if MuJoCo were missing
    assert main(["check-task", "spatial-circle", "--seeds", "0"]) == 2
    assert "ffarm check-task: error:" in capsys.readouterr().err


def test_ffarm_score_runs_the_spatial_track(tmp_path, capsys) -> None:
    """``ffarm score`` on a spatial scenario (1-s episodes): the spatial track ranked against the spatial
    DSC, its seeds one batch, and each stored number the metrics of the episode :func:`spatial_rollout` gives alone."""
    import csv
    import json

    from ffarm.evaluation.metrics import episode_metrics

    out = tmp_path / "score"
    argv = ["score", "--scenarios", "spatial-circle", "--policies", "dsc,computed-torque", "--seeds", "0-2"]
    assert main([*argv, "--duration", "1", "--out", str(out)]) == 0
    assert "spatial track (1 scenario" in capsys.readouterr().out
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert sorted((r["policy"], int(r["seed"])) for r in rows) == [
        (p, s) for p in ("computed-torque", "dsc") for s in range(3)
    ]
    board = json.loads((out / "leaderboard.json").read_text())
    assert set(board["tracks"]) == {"spatial"}
    kwargs = {**load_scenario("spatial-circle").kwargs, "duration": 1.0}
    alone = episode_metrics(spatial_rollout("computed-torque", kwargs, 1).signals())
    (row,) = [r for r in rows if r["policy"] == "computed-torque" and r["seed"] == "1"]
    for key in ("p_pos", "energy", "final_error"):
        assert float(row[key]) == pytest.approx(alone[key], rel=1e-9), key
    assert alone["energy"] > 0 and alone["p_pos"] > 0
    stored = json.loads((out / "episodes" / "computed-torque__spatial-circle__1.json").read_text())
    assert stored["batch_size"] == 3  # the scenario's seeds ran as one batch on the vector env
    # A planar-only baseline runs nowhere here: listed as "cannot run", its episode failed unstepped with the reason.
    assert main([*argv[:3], "--policies", "zero", "--seeds", "0", "--out", str(tmp_path / "zero")]) == 0
    assert re.search(r"cannot run +zero ", capsys.readouterr().out)
    stored = json.loads((tmp_path / "zero" / "episodes" / "zero__spatial-circle__0.json").read_text())
    assert stored["steps"] == 0 and stored["termination_reason"] == (
        "cannot run: baseline 'zero' has no spatial version; on FreeFloatingArm3D-v0: computed-torque, "
        "transpose-jacobian, dsc"
    )


def test_a_failed_spatial_episode_is_scored_at_every_motor_s_bound() -> None:
    from ffarm.evaluation.metrics import episode_metrics

    kwargs = {"duration": 1.0, "max_tracking_error": 0.05}  # the start is 0.1-0.5 m away: it fails at once
    run = spatial_rollout("dsc", kwargs, 0)
    metrics = episode_metrics(run.signals())
    assert run.failed and run.reason == "tracking error bound" and metrics["failed"]
    assert metrics["energy"] == pytest.approx(7 * 48.0**2 * 1.0)  # 7 motors at full voltage for the horizon
    assert metrics["p_pos"] == pytest.approx(0.05 * 1.0) and metrics["saturation_fraction"] == 1.0


def test_a_fixed_target_leaves_the_reach_of_a_robot_turning_away_from_it() -> None:
    """Why spatial-tumbling's target turns with the robot: its spin reversed, with the circle fixed, takes the
    shoulder away from the target (the reach check fails within 10 s); the shipped scenario passes (above)."""
    from ffarm.scoring.feasibility import check_spatial_run

    kwargs = {**load_scenario("spatial-circle").kwargs, "base_spin": (0.0, -0.05, -0.02), "duration": 10.0}
    check = check_spatial_run("computed-torque", kwargs, 0)
    assert not check.result.feasible and check.result.worst_time > 5.0 and check.result.outside_span is not None


def test_the_payload_spec_is_the_planar_convention() -> None:
    scenario = load_scenario("spatial-payload")
    env = FreeFloatingArm3DEnv(**scenario.kwargs)
    assert dataclasses.asdict(env.payload_spec) == {
        "capture_time": 10.0,
        "mass": (0.0, 3.0),
        "offset": (0.05, 0.1),
        "radius": (0.05, 0.1),
    }
