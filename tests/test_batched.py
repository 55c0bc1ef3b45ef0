"""The batched episode loop against the per-episode one: same signals and metrics (to 1e-9), same
failures, same files; which policies run batched and which fall back; progress reports."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest

from ffarm import cli
from ffarm.control import make_baseline
from ffarm.environments.registration import load_scenario
from ffarm.evaluation import episode_metrics, rollout
from ffarm.evaluation.batched import batched_policy, build_batched, rollout_batch, takes_batches
from ffarm.evaluation.errors import EvaluationError
from ffarm.evaluation.rollout import NON_FINITE_ACTION, PROGRESS_PERIODS, make_env
from ffarm.files import data_dir
from ffarm.policies import resolve_policy
from ffarm.scoring.store import EpisodeTask, code_fingerprint, execute, execute_batch

TOLERANCE = 1e-9
# SB3 models: batched actions differ from one-row ones by float32 rounding (ffarm.evaluation.inference), which
# the dynamics carry into the signals; docs/protocol.md states this tolerance and the leaderboard's measured differences.
SB3_TOLERANCE = 1e-5
HERE = __name__
SIGNALS = ("position_error", "velocity_error", "voltage", "rewards")


def uncertain(duration: float) -> dict:
    return {**load_scenario("uncertain").kwargs, "duration": duration}


def assert_same_episode(batched, single, tolerance: float = TOLERANCE) -> None:
    """Every signal, series and metric of two episodes agree to ``tolerance`` (relative, or absolute of the
    signal's largest magnitude, at least 1)."""

    def close(actual, desired, **kwargs) -> None:
        scale = max(1.0, float(np.abs(desired).max(initial=0.0)))
        np.testing.assert_allclose(actual, desired, rtol=tolerance, atol=tolerance * scale, **kwargs)

    a, b = batched.signals, single.signals
    assert (a.steps, a.failed, a.termination_reason, a.horizon_steps, a.dt) == (
        b.steps,
        b.failed,
        b.termination_reason,
        b.horizon_steps,
        b.dt,
    )
    for name in SIGNALS:
        close(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.saturated, b.saturated)
    for name in ("ee_pos", "target_pos", "time"):
        close(getattr(batched, name), getattr(single, name), err_msg=name)
    assert batched.observed.keys() == single.observed.keys()
    for key in batched.observed:
        close(batched.observed[key], single.observed[key], err_msg=key)
    ma, mb = episode_metrics(a), episode_metrics(b)
    assert ma.keys() == mb.keys()
    for key, value in ma.items():
        if isinstance(value, float) and isinstance(mb[key], float):
            assert value == pytest.approx(mb[key], rel=tolerance, abs=tolerance), key
        else:
            assert value == mb[key], key


def compare(
    build,
    kwargs: dict,
    seeds: list[int],
    record: tuple[str, ...] = ("joint_pos", "base_pose"),
    tolerance: float = TOLERANCE,
) -> list:
    """Run ``seeds`` batched and one by one; assert they agree to ``tolerance``; the batched episodes."""
    policy = build_batched(build, kwargs, len(seeds))
    assert policy is not None, "expected a batched form"
    episodes = rollout_batch(policy, kwargs, seeds, record=record)
    assert len(episodes) == len(seeds)
    for seed, episode in zip(seeds, episodes):
        assert_same_episode(episode, rollout(build, kwargs, seed, record=record), tolerance)
    return episodes


# ----------------------------------------------------------------------------------------------
# Baselines and failures
def test_a_baseline_batch_equals_rollout_also_for_the_rows_that_fail():
    # dsc-no-nn leaves the 3 m bound on some seeds of 'uncertain' with the paper's circle, which takes the
    # target nearer the edge of the reach (43 after ~7 s, 20 after ~13 s); on the shipped circle it does not.
    paper_circle = {"kind": "circle", "center": [0.0, 1.6], "radius": 0.3, "omega": 1.0}
    episodes = compare(
        resolve_policy("dsc-no-nn").build, {**uncertain(14.0), "trajectory": paper_circle}, [42, 43, 44, 20]
    )
    reasons = [e.signals.termination_reason for e in episodes]
    assert None in reasons and "tracking error bound" in reasons, reasons  # both kinds of row in one batch
    assert len({e.signals.steps for e in episodes}) >= 3  # rows ended at different periods


class NaNOnSomeRows:
    """The DSC, but NaN from 0.3 s on in the episodes that started with q1 > -2 rad (about half the
    seeds of 'uncertain'); batched or not (``batched = True``)."""

    batched = True

    def __init__(self, env) -> None:
        self.dsc = make_baseline("dsc", env.unwrapped.nominal_model)
        self.q1: np.ndarray | None = None

    def reset(self) -> None:
        self.dsc.reset()
        self.q1 = None

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, _ = self.dsc.predict(observation, episode_start=episode_start)
        if self.q1 is None:
            self.q1 = np.atleast_2d(observation["joint_pos"])[:, 0].copy()
        action = np.array(action, dtype=float)
        np.atleast_2d(action)[(self.q1 > -2.0) & (np.atleast_2d(observation["time"])[:, 0] >= 0.3)] = np.nan
        return action, None


def test_a_row_whose_action_is_not_finite_fails_alone():
    episodes = compare(lambda env: (NaNOnSomeRows(env), env), uncertain(1.0), [0, 1, 2, 3, 4, 5])
    failed = [e.signals.termination_reason == NON_FINITE_ACTION for e in episodes]
    assert any(failed) and not all(failed), failed
    for episode, fails in zip(episodes, failed):
        assert episode.signals.steps == (30 if fails else 100)  # unstepped from the NaN on; the others run on


class InvalidFrom:
    """The DSC, then from 0.3 s on ``bad`` (``None``, a string) or actions of 3 numbers ("shape");
    batched or not (``batched = True``)."""

    batched = True

    def __init__(self, env, bad) -> None:
        self.dsc, self.bad = make_baseline("dsc", env.unwrapped.nominal_model), bad

    def reset(self) -> None:
        self.dsc.reset()

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, _ = self.dsc.predict(observation, episode_start=episode_start)
        if np.min(observation["time"]) < 0.3:
            return action, None
        return (np.zeros((*np.shape(action)[:-1], 3)) if self.bad == "shape" else self.bad), None


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        (None, "invalid action: Python objects (NoneType None), not real numbers"),
        ("go", "invalid action: strings (str 'go'), not real numbers"),
        ("shape", "invalid action: shape (3,), expected (2,)"),
    ],
)
def test_an_invalid_action_fails_the_rows_as_rollout_fails_the_episode(bad, reason):
    episodes = compare(lambda env: (InvalidFrom(env, bad), env), uncertain(1.0), [0, 1, 2])
    for episode in episodes:  # unstepped from 0.3 s on, a failure with the reason, as one by one
        assert (episode.signals.steps, episode.signals.termination_reason) == (30, reason)
        assert episode.signals.failed


def test_with_noisy_sensors_the_batch_measures_the_true_state_as_rollout_does():
    kwargs = {**uncertain(1.0), "obs_noise": 0.02}
    episodes = compare(resolve_policy("dsc").build, kwargs, [0, 1, 2], record=("ee_pos",))
    for episode in episodes:  # the policy saw noisy positions; the metrics' kinematics are the truth
        assert np.abs(episode.observed["ee_pos"] - episode.ee_pos).max() > 0.02


def test_on_a_noisy_mixture_each_row_measures_its_members_true_state_as_rollout_does():
    spec = load_scenario("train-mix")  # members with other trajectories and spreads, drawn per seed
    kwargs = {**spec.kwargs, "duration": 4.5, "obs_noise": 0.01}  # overrides every member; past the grasp at 4 s
    episodes = compare(resolve_policy("dsc").build, kwargs, list(range(6)), record=("ee_pos",))
    assert len({e.member for e in episodes}) > 1  # the batch holds rows of several members


# ----------------------------------------------------------------------------------------------
# Shipped SB3 policies: through ResidualWrapper, ActionRepeat and FlatObservation (the archived
# single-seed models of ffarm 0.2 cover the wrapper chains the leaderboard's rows do not)
ARCHIVE = data_dir("baselines") / "archive"


@pytest.mark.parametrize(
    ("name", "duration", "seeds"),
    [
        ("residual-sac", 8.0, [0, 1, 2, 7]),  # velocity residual, fade-out over 3-5 s, time feature, repeat 5
        ("residual-sac-voltage", 2.0, [0, 3, 5]),  # voltage residual with the base's action in the observation
        ("sac-scratch", 30.0, [0, 1, 2, 3, 4]),  # FlatObservation then ActionRepeat; fails early, at different periods
    ],
)
def test_shipped_sb3_policies_batched_equal_rollout(name, duration, seeds):
    pytest.importorskip("stable_baselines3")
    build, kwargs = resolve_policy(str(ARCHIVE / name)).build, uncertain(duration)
    if name != "sac-scratch":
        compare(build, kwargs, seeds, tolerance=SB3_TOLERANCE)
        return
    # sac-scratch diverges: the rounding grows with the error (to 5e-3 m before the bound), so only
    # how and when each episode ends is compared, and the tracking error over the first half of the episode.
    episodes = rollout_batch(build_batched(build, kwargs, len(seeds)), kwargs, seeds)
    for seed, episode in zip(seeds, episodes):
        single = rollout(build, kwargs, seed)
        a, b = episode.signals, single.signals
        assert (a.steps, a.failed, a.termination_reason) == (b.steps, b.failed, b.termination_reason)
        head = a.steps // 2
        np.testing.assert_allclose(a.position_error[:head], b.position_error[:head], atol=SB3_TOLERANCE)
    assert all(e.signals.failed for e in episodes) and len({e.signals.steps for e in episodes}) > 1


def test_sb3_models_batched_actions_are_their_one_row_actions_to_the_tolerance():
    pytest.importorskip("stable_baselines3")
    from ffarm.evaluation.inference import ACTION_TOLERANCE, BatchedSB3
    from ffarm.policies.sources import _load_sb3, load_policy_file

    rng = np.random.default_rng(7)
    worst = 0.0
    for folder in (
        ARCHIVE / "residual-sac",
        ARCHIVE / "residual-sac-voltage",
        ARCHIVE / "sac-scratch",
        ARCHIVE / "residual-ppo",
    ):
        source = resolve_policy(str(folder))
        spec = load_policy_file(source.target)
        model = _load_sb3(str(spec.model), spec.algorithm or "SAC", source.fingerprint)
        wrapped = BatchedSB3(model)
        assert takes_batches(wrapped)
        for n in (3, 17, 64):
            obs = (2.0 * rng.standard_normal((n, *model.observation_space.shape))).astype(np.float32)
            batch, _ = wrapped.predict(obs, deterministic=True)
            rows = np.stack([model.predict(o, deterministic=True)[0] for o in obs])
            np.testing.assert_allclose(batch, rows, rtol=0, atol=ACTION_TOLERANCE, err_msg=f"{folder}, {n} rows")
            worst = max(worst, float(np.abs(batch - rows).max()))
    assert worst > 0.0  # float32 rounding does differ: the tolerance is needed (docs/protocol.md)


# ----------------------------------------------------------------------------------------------
# Which policies run batched
class SingleObservation:
    """A user's policy that knows nothing of batches (a PD law on the joints)."""

    def __init__(self, env) -> None:
        self.max_voltage = env.unwrapped.max_voltage

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        q, dq = observation["joint_pos"], observation["joint_vel"]
        return (-20.0 * (q - np.array([-1.5, 1.5])) - 5.0 * dq) / self.max_voltage, state


class DeclaredBatched(SingleObservation):
    batched = True  # the same arithmetic works row-wise on (n, 2) arrays


def test_what_runs_batched():
    env = make_env({"duration": 0.1})
    dsc = make_baseline("dsc", env.unwrapped.nominal_model)
    assert takes_batches(dsc) and takes_batches(DeclaredBatched(env)) and not takes_batches(SingleObservation(env))
    assert batched_policy(SingleObservation(env), env, env, 3) is None  # a user's single-observation policy
    assert batched_policy(dsc, gym.wrappers.ClipAction(env), env, 3) is None  # a wrapper without a batched form
    assert batched_policy(dsc, env, make_env({"duration": 0.1}), 3) is None  # not a chain around the base env
    assert batched_policy(dsc, env, env, 3) is dsc


def tasks_for(policy: str, kwargs: dict, seeds: list[int], tmp_path) -> list[EpisodeTask]:
    source = resolve_policy(policy)
    return [EpisodeTask(source, "uncertain", kwargs, seed, 1, str(tmp_path), code_fingerprint()) for seed in seeds]


@pytest.mark.parametrize(("policy", "batch_size"), [(f"{HERE}:SingleObservation", 1), (f"{HERE}:DeclaredBatched", 3)])
def test_execute_batch_writes_the_records_execute_writes(tmp_path, policy, batch_size):
    kwargs = uncertain(0.5)
    batch = execute_batch(tasks_for(policy, kwargs, [0, 1, 2], tmp_path / "batch"))
    alone = [execute(task) for task in tasks_for(policy, kwargs, [0, 1, 2], tmp_path / "alone")]
    for b, a in zip(batch, alone):
        assert b.batch_size == batch_size and a.batch_size == 1
        assert (b.seed, b.steps, b.termination_reason, b.config_hash) == (
            a.seed,
            a.steps,
            a.termination_reason,
            a.config_hash,
        )
        for key, value in b.metrics.items():
            assert value == (
                pytest.approx(a.metrics[key], rel=TOLERANCE, abs=TOLERANCE)
                if isinstance(value, float)
                else a.metrics[key]
            ), key
    with (
        np.load(tmp_path / "batch" / f"{HERE.replace(':', '_')}_{policy.split(':')[1]}__uncertain__2.npz") as b,
        np.load(tmp_path / "alone" / f"{HERE.replace(':', '_')}_{policy.split(':')[1]}__uncertain__2.npz") as a,
    ):
        for key in a.files:
            np.testing.assert_allclose(b[key], a[key], rtol=TOLERANCE, atol=TOLERANCE)


class NaNAgent:
    """NaN actions for every row (a batched array observation, or one Dict observation)."""

    batched = True

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.full((1 if isinstance(observation, dict) else len(observation), 2), np.nan), state


def test_an_error_in_a_batch_names_its_seeds(tmp_path):
    # ResidualWrapper raises on a NaN agent action (it is not the env's failure); the batch does too.
    env = make_env(uncertain(0.2))
    from ffarm.learning.residual import ResidualWrapper

    policy = ResidualWrapper(env, base="dsc").batched_policy(NaNAgent(), 2)
    with pytest.raises(ValueError, match=r"action must be finite.*row\(s\) \[0, 1\]"):
        rollout_batch(policy, uncertain(0.2), [0, 1])
    folder = tmp_path / "residual-nan"
    folder.mkdir()
    (folder / "policy.toml").write_text(
        f'loader = "{HERE}:nan_factory"\n[[wrappers]]\n'
        'target = "ffarm.learning.residual:ResidualWrapper"\nkwargs = {}\n'
    )
    with pytest.raises(
        EvaluationError, match=r"on uncertain, seeds 4, 5 \(one batch\): ValueError: action must be finite"
    ):
        execute_batch(tasks_for(str(folder), uncertain(0.2), [4, 5], tmp_path / "episodes"))


def nan_factory(env, directory) -> NaNAgent:
    return NaNAgent()


# ----------------------------------------------------------------------------------------------
# Progress and the scoring run
def test_progress_adds_up_to_the_episodes_as_they_run():
    kwargs = uncertain(3.05)  # 305 periods
    calls: list[float] = []
    policy = build_batched(resolve_policy("dsc").build, kwargs, 4)
    episodes = rollout_batch(policy, kwargs, [0, 1, 2, 3], progress=calls.append)
    assert len(episodes) == 4
    assert calls[:3] == pytest.approx([4 * PROGRESS_PERIODS / 305] * 3) and math.fsum(calls) == pytest.approx(4.0)
    assert len(calls) == 4  # every PROGRESS_PERIODS periods, then the rest
    alone: list[float] = []
    rollout(resolve_policy("dsc").build, kwargs, 0, progress=alone.append)
    assert alone == pytest.approx([PROGRESS_PERIODS / 305] * 3 + [5 / 305])
    failing: list[float] = []
    assert rollout(lambda env: (NaNAgent(), env), kwargs, 1, progress=failing.append).signals.steps == 0
    assert failing == [1.0]  # an episode that ends early counts whole


def test_a_resumed_batch_runs_only_its_missing_seeds_with_the_same_numbers(tmp_path):
    def run(out: str, seeds: str) -> dict:
        args = ["--policies", "dsc", "--scenarios", "uncertain", "--seeds", seeds, "--duration", "0.5"]
        assert (
            cli.main(["score", "--out", str(tmp_path / out), "--no-progress", "--no-plots", "--workers", "1", *args])
            == 0
        )
        return {r["seed"]: r for r in (json.loads(p.read_text()) for p in (tmp_path / out / "episodes").glob("*.json"))}

    run("resumed", "0-1")
    resumed = run("resumed", "0-4")
    assert {seed: r["batch_size"] for seed, r in resumed.items()} == {0: 2, 1: 2, 2: 3, 3: 3, 4: 3}
    fresh = run("fresh", "0-4")
    assert {seed: r["batch_size"] for seed, r in fresh.items()} == dict.fromkeys(range(5), 5)
    for seed in range(5):
        assert resumed[seed]["metrics"] == fresh[seed]["metrics"]  # batching changes no number


def test_run_episodes_batches_when_it_can_and_gives_rollouts_numbers_either_way():
    """What the training evaluations call: a batched policy and a single-observation one."""
    from ffarm.evaluation.batched import run_episodes

    kwargs, seeds = uncertain(1.0), [3, 4]
    for build in (
        lambda env: (make_baseline("dsc", env.unwrapped.nominal_model), env),
        lambda env: (SingleObservationPD(), env),
    ):
        for episode, seed in zip(run_episodes(build, kwargs, seeds), seeds):
            assert_same_episode(episode, rollout(build, kwargs, seed))


class SingleObservationPD:
    """A user's policy that only takes one observation at a time (no ``batched`` flag): runs one by one."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.clip(-0.5 * np.asarray(obs["joint_vel"]), -1, 1).astype(np.float32), None


def test_scenarios_of_one_batch_key_share_a_batch_with_the_numbers_of_their_own(tmp_path):
    """ffarm score runs a policy's scenarios that share their settings as one batch (rows given their
    member): every record, metric for metric and series for series, is its scenario's batch alone."""
    from ffarm.evaluation.batched import batch_key
    from ffarm.scoring.pipeline import batches

    short = {name: {**load_scenario(name).kwargs, "duration": 0.5} for name in ("paper", "uncertain", "payload")}
    short["payload"]["payload"] = {**short["payload"]["payload"], "capture_time": 0.2}  # grasped within the batch
    source = resolve_policy("dsc")

    def tasks(folder, names):
        return [
            EpisodeTask(source, name, short[name], seed, 1, str(tmp_path / folder), code_fingerprint())
            for name in names
            for seed in ((0,) if name == "paper" else (0, 1, 2))
        ]

    merged = execute_batch(tasks("merged", short))
    assert {r.batch_size for r in merged} == {7}
    alone = [record for name in short for record in execute_batch(tasks(name, [name]))]
    for m, a in zip(merged, alone):
        assert (m.scenario, m.seed, m.member, m.config_hash) == (a.scenario, a.seed, None, a.config_hash)
        assert m.metrics == a.metrics and (m.steps, m.termination_reason) == (a.steps, a.termination_reason)
        stem = f"dsc__{m.scenario}__{m.seed}.npz"
        with np.load(tmp_path / "merged" / stem) as x, np.load(tmp_path / m.scenario / stem) as y:
            assert all(np.array_equal(x[key], y[key]) for key in y.files)
    # which scenarios share a batch: the state track's; another observation or drive runs alone
    assert batch_key(short["paper"]) == batch_key(short["payload"])
    suite = {name: load_scenario(name).kwargs for name in ("paper", "uncertain", "no-velocity", "realistic")}
    planned = [
        EpisodeTask(source, name, kwargs, seed, 3, str(tmp_path), "code")
        for name, kwargs in suite.items()
        for seed in (0, 1)
    ]
    groups = [{planned[i].scenario for i in group} for group in batches(planned, range(len(planned)))]
    assert groups == [{"paper", "uncertain"}, {"no-velocity"}, {"realistic"}]


def test_batched_sb3_inference_runs_on_one_torch_thread_and_restores_the_setting():
    """One thread whatever the process's setting (ffarm.evaluation.inference: workers fill the cores),
    and the caller's setting back after the call, also when the model raises."""
    torch = pytest.importorskip("torch")
    from ffarm.evaluation.inference import BatchedSB3

    class Model:
        seen: list[int] = []

        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            self.seen.append(torch.get_num_threads())
            if observation is None:
                raise RuntimeError("no observation")
            return np.zeros((len(observation), 2)), state

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        batched = BatchedSB3(Model())
        assert batched.predict(np.zeros((3, 4)))[0].shape == (3, 2)
        with pytest.raises(RuntimeError, match="no observation"):
            batched.predict(None)
        assert Model.seen == [1, 1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
