"""A spatial scenario's seeds as one batch on the vector env (``ffarm score``'s path) against the episodes run one
by one (:func:`ffarm.evaluation.spatial.spatial_rollout`): every sample, voltage, reward and metric, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import build_batched, run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.evaluation.rollout import rollout
from ffarm.evaluation.spatial import spatial_rollout, spatial_rollout_batch
from ffarm.policies.sources import resolve_policy

SEEDS = [3, 40, 7]


def short(name: str, duration: float = 0.6) -> dict:
    """The scenario's arguments over ``duration`` s; a payload grasped half way."""
    kwargs = {**load_scenario(name).kwargs, "duration": duration}
    if "payload" in kwargs:
        kwargs["payload"] = {**kwargs["payload"], "capture_time": duration / 2}
    return kwargs


def assert_same(a, b, what: str) -> None:
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == np.asarray(y).dtype and np.array_equal(x, y), (what, field.name)
        else:
            assert x == y, (what, field.name, x, y)


@pytest.mark.parametrize(
    ("scenario", "policy"),
    [
        ("spatial-circle", "dsc"),
        ("spatial-figure8", "computed-torque"),
        ("spatial-uncertain", "transpose-jacobian"),
        ("spatial-tumbling", "dsc"),
        ("spatial-payload", "dsc"),
        ("spatial-payload", "computed-torque"),
    ],
)
def test_a_batch_is_the_episodes_one_by_one(scenario: str, policy: str) -> None:
    kwargs = short(scenario)
    build = resolve_policy(policy).build
    batched = build_batched(build, kwargs, len(SEEDS))
    assert batched is not None  # the spatial controllers take batches
    runs = spatial_rollout_batch(batched, kwargs, SEEDS)
    for seed, run in zip(SEEDS, runs):
        alone = spatial_rollout(build, kwargs, seed)
        assert_same(run, alone, f"{scenario} {policy} seed {seed}")  # samples, params, failure, bounds
        assert len(run.rewards) == 60 and not run.failed
    if "payload" in kwargs:  # the grasp happened in the batch: the velocities jumped, not the positions
        assert runs[0].params == spatial_rollout(build, kwargs, SEEDS[0]).params
    if kwargs.get("param_spread"):
        assert runs[0].params != runs[1].params
    # ffarm score's path: the same metrics
    episodes = run_episodes(build, kwargs, SEEDS)
    for seed, episode in zip(SEEDS, episodes):
        one = rollout(build, kwargs, seed)
        assert episode_metrics(episode.signals) == episode_metrics(one.signals)
        assert_same(episode.signals, one.signals, f"signals seed {seed}")


def test_rows_that_fail_stop_where_their_episode_ends() -> None:
    """A tight tracking bound and a large start offset: some rows terminate early, the others run on."""
    kwargs = {**short("spatial-circle", 1.0), "max_tracking_error": 0.3, "joint_angle_noise": 0.4}
    seeds = list(range(20_000, 20_008))
    build = resolve_policy("transpose-jacobian").build
    runs = spatial_rollout_batch(build_batched(build, kwargs, len(seeds)), kwargs, seeds)
    lengths = {len(run.rewards) for run in runs}
    assert any(run.failed for run in runs) and any(not run.failed for run in runs), lengths
    for seed, run in zip(seeds, runs):
        alone = spatial_rollout(build, kwargs, seed)
        assert_same(run, alone, f"seed {seed}")
        assert len(run.qpos) == len(run.rewards) + 1


class OneRow:
    """A user's policy that takes one observation only: it keeps the one-by-one path."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        assert obs["time"].shape == (1,)
        return np.zeros(7, dtype=np.float32), None


def test_a_single_observation_policy_runs_one_by_one() -> None:
    kwargs = short("spatial-circle", 0.2)
    build = lambda env: (OneRow(), env)  # noqa: E731
    assert build_batched(build, kwargs, 2) is None
    episodes = run_episodes(build, kwargs, [1, 2])
    assert [len(e.signals.rewards) for e in episodes] == [20, 20]


# ----------------------------------------------------------------------------------------------
# What ffarm score runs on the spatial track besides the spatial controllers
RESIDUALS = {"voltage": 'target = "voltage", scale = 5.0', "velocity": 'target = "velocity", scale = 0.2'}


@pytest.fixture(scope="module", params=list(RESIDUALS))
def residual_folder(request, tmp_path_factory) -> str:
    """A policy folder as ``ffarm train`` writes one on a spatial scenario: an (untrained, randomly initialized,
    so acting) PPO voltage or velocity residual on the spatial DSC."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from ffarm.environments.spatial import FreeFloatingArm3DEnv
    from ffarm.learning.spatial import SpatialResidualWrapper

    target = request.param
    kwargs = {"target": target, "scale": 5.0 if target == "voltage" else 0.2, "include_time": True}
    env = SpatialResidualWrapper(FreeFloatingArm3DEnv(**short("spatial-uncertain", 0.3)), base="dsc", **kwargs)
    folder = tmp_path_factory.mktemp(f"spatial-residual-{target}")
    PPO("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu").save(folder / "model.zip")
    (folder / "policy.toml").write_text(
        'loader = "sb3"\nmodel = "model.zip"\nalgorithm = "PPO"\n\n[[wrappers]]\n'
        'target = "ffarm.learning.spatial:SpatialResidualWrapper"\n'
        f'kwargs = {{ base = "dsc", {RESIDUALS[target]}, include_time = true }}\n'
    )
    return str(folder)


def test_a_spatial_residual_runs_batched_as_one_by_one_to_the_tolerance(residual_folder: str) -> None:
    """The SB3 residual behind SpatialResidualWrapper runs as one batch (one forward per period for every row, the
    base one batched controller): its episodes are those run one by one up to float32 rounding of the forward."""
    from ffarm.evaluation.inference import ACTION_TOLERANCE
    from ffarm.learning.spatial import SpatialResidualAgent

    kwargs = short("spatial-uncertain", 0.3)
    source = resolve_policy(residual_folder)
    assert isinstance(build_batched(source.build, kwargs, len(SEEDS)), SpatialResidualAgent)
    batched = run_episodes(source.build, kwargs, SEEDS)
    dsc = run_episodes(resolve_policy("dsc").build, kwargs, SEEDS)
    for seed, episode, base in zip(SEEDS, batched, dsc):
        alone = rollout(source.build, kwargs, seed)
        a, b = episode.signals, alone.signals
        assert len(a.voltage) == len(b.voltage) == 30 and not a.failed
        # an action within ACTION_TOLERANCE is a voltage within scale * ACTION_TOLERANCE (V) (a velocity: the
        # base's gain times scale * ACTION_TOLERANCE), then the dynamics over 30 periods
        np.testing.assert_allclose(a.voltage, b.voltage, rtol=0, atol=100 * 5.0 * ACTION_TOLERANCE)
        assert episode_metrics(a)["p_pos"] == pytest.approx(episode_metrics(b)["p_pos"], rel=1e-6)
        assert np.abs(a.voltage - base.signals.voltage).max() > 0.1  # the residual acts: this is not the DSC


def test_a_policy_of_the_other_robot_cannot_run_there(residual_folder: str) -> None:
    """A planar policy on a spatial scenario, the spatial residual on a planar one: each episode fails unstepped,
    "cannot run" (a batch of them in one reset), the same episode as run alone."""
    spatial, planar = short("spatial-circle", 0.2), {**load_scenario("uncertain").kwargs, "duration": 0.2}
    for name, kwargs in (("residual-mix", spatial), ("dsc-tuned", spatial), ("ppo-scratch", spatial),
                         ("zero", spatial), (residual_folder, planar)):  # fmt: skip
        source = resolve_policy(name)
        batch = run_episodes(source.build, kwargs, SEEDS)
        for seed, episode in zip(SEEDS, batch):
            signals, alone = episode.signals, rollout(source.build, kwargs, seed).signals
            assert signals.failed and len(signals.voltage) == 0, name
            assert signals.termination_reason.startswith("cannot run: "), (name, signals.termination_reason)
            assert signals.termination_reason == alone.termination_reason
            assert episode_metrics(signals) == episode_metrics(alone)


def test_the_default_suite_holds_the_spatial_track() -> None:
    from ffarm.environments.registration import scenario_names, spatial_scenario_names, suite_names
    from ffarm.scoring.pipeline import resolve_scenarios

    assert suite_names() == scenario_names() + spatial_scenario_names() and len(spatial_scenario_names()) == 5
    assert [s.name for s in resolve_scenarios(None)] == suite_names()
