"""``ffarm train`` on the spatial suite: the voltage residual on the spatial DSC (ffarm.learning.spatial)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("mujoco")

from ffarm import cli, policies, scoring
from ffarm.control.spatial import make_spatial_baseline
from ffarm.environments.registration import load_scenario
from ffarm.environments.spatial import FreeFloatingArm3DEnv
from ffarm.files import data_dir
from ffarm.learning import hyperparams
from ffarm.learning.spatial import SpatialResidualSB3VecEnv, SpatialResidualWrapper, make_spatial_vector, spatial_flat

# spatial-circle's draws (a 5 % spread, joint noise) on a 0.15-s horizon: episodes end within a test
KWARGS = {"param_spread": 0.05, "joint_angle_noise": 0.05, "duration": 0.15}


def test_a_zero_residual_is_the_spatial_dsc_bit_for_bit() -> None:
    dsc_env = FreeFloatingArm3DEnv(**KWARGS)
    dsc = make_spatial_baseline("dsc", dsc_env)
    env = SpatialResidualWrapper(FreeFloatingArm3DEnv(**KWARGS), base="dsc", scale=5.0, include_time=True)
    assert env.observation_space.shape == (50 + 7 + 1,) and env.action_space.shape == (7,)
    obs, _ = dsc_env.reset(seed=20_000)
    env.reset(seed=20_000)
    first, done, steps = True, False, 0
    while not done:
        action, _ = dsc.predict(obs, episode_start=np.array([first]))
        obs, reward, terminated, truncated, info = dsc_env.step(action)
        _, r, term, trunc, info_r = env.step(np.zeros(7))
        assert (
            np.array_equal(info_r["voltage"], info["voltage"])
            and r == reward
            and (term, trunc) == (terminated, truncated)
        )
        assert np.array_equal(info_r["base_voltage"], np.asarray(action, dtype=float) * 48.0)
        first, done, steps = False, terminated or truncated, steps + 1
    assert steps == 15 and np.any(info["voltage"] != 0.0)


def test_a_velocity_residual_shifts_the_reference_the_base_sees() -> None:
    """A zero velocity residual is the spatial DSC bit for bit; a unit one is the DSC on a reference velocity moved
    by ``scale`` m/s (a base of its own, fed the shifted observations, gives the same voltages)."""
    from ffarm.learning.residual import shifted_reference

    for shift in (0.0, 1.0):
        env = SpatialResidualWrapper(FreeFloatingArm3DEnv(**KWARGS), base="dsc", target="velocity", scale=0.2)
        assert env.action_space.shape == (3,) and env.observation_space.shape == (50,)
        twin_env = FreeFloatingArm3DEnv(**KWARGS)
        twin = make_spatial_baseline("dsc", twin_env)
        env.reset(seed=20_003)
        obs, _ = twin_env.reset(seed=20_003)
        first, done = True, False
        while not done:
            seen = shifted_reference(obs, np.full(3, 0.2 * shift))
            action, _ = twin.predict(seen, episode_start=np.array([first]))
            obs, _, terminated, truncated, info = twin_env.step(action)
            _, _, _, _, info_r = env.step(np.full(3, shift))
            assert np.array_equal(info_r["voltage"], info["voltage"])
            assert np.array_equal(info_r["residual_velocity"], np.full(3, 0.2 * shift))
            first, done = False, terminated or truncated
    with pytest.raises(ValueError, match="include_base_action needs target='voltage'"):
        SpatialResidualWrapper(FreeFloatingArm3DEnv(**KWARGS), target="velocity", include_base_action=True)


def test_a_unit_residual_adds_scale_volts() -> None:
    env = SpatialResidualWrapper(FreeFloatingArm3DEnv(**KWARGS), base="dsc", scale=2.0)
    env.reset(seed=20_001)
    _, _, _, _, info = env.step(np.full(7, 3.0))  # clipped to 1
    assert np.allclose(info["voltage"], np.clip(info["base_voltage"] + 2.0, -48.0, 48.0), rtol=0, atol=1e-12)
    assert np.array_equal(info["residual_voltage"], np.full(7, 2.0))


@pytest.mark.parametrize(
    "target",
    [{"target": "voltage", "scale": 5.0}, {"target": "velocity", "scale": 0.2, "fade_out": (0.05, 0.1)}],
    ids=["voltage", "velocity"],
)
def test_the_native_vec_env_rows_are_the_wrapped_single_envs(target: dict) -> None:
    """Rows over episodes that end and reset (drawing a new spread plant) equal ``DummyVecEnv`` of wrapped envs."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    wrapper_kwargs = {**target, "include_time": True, "residual_penalty": 0.1, "log_error_weight": 0.5}
    native = SpatialResidualSB3VecEnv(make_spatial_vector(3, **KWARGS), base="dsc", **wrapper_kwargs)
    dummy = DummyVecEnv(
        [lambda: SpatialResidualWrapper(FreeFloatingArm3DEnv(**KWARGS), base="dsc", **wrapper_kwargs)] * 3
    )
    assert native.observation_space == dummy.observation_space and native.action_space == dummy.action_space
    for venv in (native, dummy):
        venv.seed(10_000)
    obs_n, obs_d = native.reset(), dummy.reset()
    assert np.array_equal(obs_n, obs_d)
    rng = np.random.default_rng(0)
    flat = 50  # the flat view; the terminal observation's base command is the period before's
    ends = 0
    size = native.action_space.shape[0]
    assert size == (7 if target["target"] == "voltage" else 3)
    for _ in range(40):
        actions = rng.uniform(-1.2, 1.2, (3, size)).astype(np.float32)
        obs_n, rew_n, done_n, info_n = native.step(actions)
        obs_d, rew_d, done_d, info_d = dummy.step(actions)
        assert np.array_equal(obs_n, obs_d) and np.array_equal(rew_n, rew_d) and np.array_equal(done_n, done_d)
        for i in np.flatnonzero(done_n):
            assert np.array_equal(info_n[i]["terminal_observation"][:flat], info_d[i]["terminal_observation"][:flat])
            assert info_n[i]["TimeLimit.truncated"] == info_d[i]["TimeLimit.truncated"]
            ends += 1
    assert ends == 6  # two episodes of 15 periods per row, with a new plant drawn at each reset
    rows = [plant.params for plant in native.venv.plants]  # each row's drawn plant
    assert rows[0].robot.base_mass != rows[1].robot.base_mass != native.venv.true_params[0].robot.base_mass


def test_the_flat_view_is_gymnasiums_flatten() -> None:
    from gymnasium.spaces import flatten

    env = FreeFloatingArm3DEnv(**KWARGS)
    obs, _ = env.reset(seed=20_002)
    keys = tuple(env.observation_space.spaces)
    assert np.array_equal(spatial_flat(obs, keys), flatten(env.observation_space, obs).astype(np.float32))


def shortened(name: str, folder: Path) -> str:
    """The spatial scenario ``name`` with a 0.3-s horizon (evaluations and scores use the scenario's) and a
    payload, if any, grasped at 0.15 s."""
    from ffarm.files import data_dir

    text = (data_dir("envs") / f"{name}.toml").read_text()
    assert "duration = 20.0" in text and 'id = "' in text
    path = folder / f"{name}-short.toml"
    text = text.replace("duration = 20.0", "duration = 0.3").replace("capture_time = 10.0", "capture_time = 0.15")
    path.write_text(re.sub(r'^id = ".*"$', 'id = ""', text, flags=re.M))
    return str(path)


@pytest.fixture(scope="module")
def short_circle(tmp_path_factory) -> str:
    return shortened("spatial-circle", tmp_path_factory.mktemp("scenario"))


TINY = ["n_envs=4", "n_steps=32", "batch_size=64", "eval_freq=100000", "n_eval_episodes=2", "checkpoint_freq=100000",
        "policy_kwargs.net_arch=[16,16]", "env.duration=0.2"]  # fmt: skip


def test_ffarm_train_writes_a_folder_ffarm_score_loads(short_circle: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["train", "--algo", "ppo", "--base", "dsc", "--scenario", short_circle, "--timesteps", "256"]
    argv += ["--out", str(out), "--eval-seeds", "20000-20001", "--no-progress"]
    assert cli.main([*argv, *(x for o in TINY for x in ("--set", o))]) == 0
    text = (out / "policy.toml").read_text()
    assert 'target = "ffarm.learning.spatial:SpatialResidualWrapper"' in text and "scale = 0.2" in text
    history = json.loads((out / "evaluations.json").read_text())
    # The zero-initialized residual is the spatial DSC alone on the same episodes.
    assert history["evaluations"][0]["p_pos"] == history["reference"]["p_pos"]
    assert history["evaluations"][-1]["timesteps"] >= 256
    source = policies.resolve_policy(str(out))
    outcome = scoring.run_episode(source, load_scenario(short_circle).kwargs, seed=20_000)
    assert outcome.steps == 30 and np.isfinite(outcome.metrics["p_pos"])
    dsc = scoring.run_episode(policies.resolve_policy("dsc"), load_scenario(short_circle).kwargs, seed=20_000)
    assert dsc.steps == 30 and dsc.metrics["p_pos"] == pytest.approx(outcome.metrics["p_pos"], rel=0.5)


@pytest.mark.parametrize("vec_env", ["native", "dummy"])
def test_spin_and_payload_scenarios_train_natively_and_on_single_envs(vec_env: str, tmp_path: Path) -> None:
    """spatial-tumbling's base_spin and spatial-payload's capture: the native batch draws them per row, and
    vec_env = "dummy" trains on wrapped single envs; both write a policy that scores."""
    for name in ("spatial-tumbling", "spatial-payload"):
        scenario = shortened(name, tmp_path)
        out = tmp_path / f"{name}-{vec_env}"
        argv = ["train", "--algo", "ppo", "--scenario", scenario, "--timesteps", "128", "--out", str(out)]
        argv += ["--eval-seeds", "20000", "--no-progress", "--set", f"vec_env={vec_env}"]
        assert cli.main([*argv, *(x for o in TINY for x in ("--set", o))]) == 0
        outcome = scoring.run_episode(policies.resolve_policy(str(out)), load_scenario(scenario).kwargs, seed=20_000)
        assert outcome.steps == 30 and np.isfinite(outcome.metrics["p_pos"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--base", "dsc-observer"], "--base 'dsc-observer' cannot train on a spatial scenario"),
        (["--base", "none"], "--base none cannot train on a spatial scenario"),
        (["--algo", "sac"], "no table [residual_spatial.sac] (on a spatial scenario: --algo ppo)"),
        (["--set", "action_repeat=2"], "action_repeat must be 1 on the native spatial batch"),
        (["--set", "residual_target=torque"], "target must be one of ('voltage', 'velocity')"),
    ],
)
def test_unsupported_spatial_runs_are_clear_errors(argv: list[str], message: str, tmp_path: Path, capsys) -> None:
    base = ["train", "--algo", "ppo", "--scenario", "spatial-circle", "--out", str(tmp_path), "--no-progress"]
    assert cli.main([*base, *argv]) == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_the_shipped_spatial_table_plans() -> None:
    plan = hyperparams.make_plan(hyperparams.TrainConfig(algo="ppo", scenario="spatial-circle", out="unused"))
    assert plan.vec_env == "native" and plan.residual_kwargs == {
        "target": "velocity",
        "scale": 0.2,
        "include_base_action": False,
        "include_time": True,
        "fade_out": [3.0, 5.0],
    }
    shipped = (data_dir("baselines") / "residual-spatial" / "policy.toml").read_text()
    assert str(plan.residual_kwargs["fade_out"]).replace(" ", "") in shipped.replace(" ", "")  # the shipped recipe
    assert 'target = "velocity", scale = 0.2, include_base_action = false, include_time = true' in shipped
