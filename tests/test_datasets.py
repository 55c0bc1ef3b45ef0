"""``ffarm dataset``: a Minari dataset that round-trips and replays, on training seeds only."""

from __future__ import annotations

import numpy as np
import pytest

from ffarm import cli

minari = pytest.importorskip("minari")
pytest.importorskip("jax", reason="Minari's DataCollector needs jax (minari[create], the data extra)")

SEEDS = (10000, 10001, 30000)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("datasets")
    args = [
        "dataset",
        "dsc",
        "--scenario",
        "uncertain",
        "--seeds",
        "10000-10001,30000",
        "--duration",
        "0.5",
        "--out",
        str(out),
    ]
    assert cli.main(args) == 0
    return out


def _load(out, monkeypatch, name="ffarm/uncertain/dsc-v0"):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    return minari.load_dataset(name)


def test_the_dataset_loads_with_every_field(dataset, monkeypatch):
    data = _load(dataset, monkeypatch)
    assert data.total_episodes == 3 and data.total_steps == 3 * 50  # 0.5 s at 100 Hz
    seeds = [m["seed"] for m in data.storage.get_episode_metadata(range(3))]
    assert seeds == list(SEEDS)
    episode = next(data.iterate_episodes())
    assert set(episode.observations) >= {"ee_pos", "joint_pos", "base_pose", "target_pos"}
    assert episode.actions.shape == (50, 2) and episode.actions.dtype == np.float64
    assert episode.rewards.shape == episode.terminations.shape == episode.truncations.shape == (50,)
    assert episode.truncations[-1] and not episode.terminations.any()  # the horizon ends it
    assert episode.infos["state"].shape == (51, 12)  # the true s = (g, dg, i) at every sample
    # uncertain has no sensor noise: the true kinematics of the infos are the observed ones
    assert np.allclose(episode.infos["ee_pos"], episode.observations["ee_pos"], atol=1e-12)
    assert np.allclose(episode.infos["state"][:, 3:5], episode.observations["joint_pos"], atol=1e-12)


def test_replaying_the_actions_gives_the_same_observations(dataset, monkeypatch):
    data = _load(dataset, monkeypatch)
    env = data.recover_environment()
    for episode, meta in zip(data.iterate_episodes(), data.storage.get_episode_metadata(range(data.total_episodes))):
        obs, _ = env.reset(seed=int(meta["seed"]))
        assert np.array_equal(env.unwrapped.state, episode.infos["state"][0])
        for k, action in enumerate(episode.actions):
            obs, reward, terminated, truncated, _ = env.step(action)
            assert (
                reward == episode.rewards[k]
                and terminated == episode.terminations[k]
                and truncated == episode.truncations[k]
            )
            for key, value in obs.items():
                assert np.array_equal(value, episode.observations[key][k + 1]), (meta["seed"], k, key)
            assert np.array_equal(env.unwrapped.state, episode.infos["state"][k + 1])
    episodes = list(data.iterate_episodes())
    assert not np.array_equal(episodes[0].infos["state"][0], episodes[1].infos["state"][0])  # seeds draw other plants


@pytest.mark.parametrize(
    "seeds, split", [("0-2", "test"), ("9999", "test"), ("20000", "validation"), ("10000,25000", "validation")]
)
def test_test_and_validation_seeds_are_refused(tmp_path, capsys, seeds, split):
    assert cli.main(["dataset", "dsc", "--scenario", "paper", "--seeds", seeds, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"is a {split} seed" in err and "takes training seeds" in err
    assert not list(tmp_path.rglob("*.hdf5"))


def test_an_existing_dataset_and_a_policy_that_cannot_run_are_refused(dataset, capsys, tmp_path):
    assert (
        cli.main(
            [
                "dataset",
                "dsc",
                "--scenario",
                "uncertain",
                "--seeds",
                "10005",
                "--duration",
                "0.1",
                "--out",
                str(dataset),
            ]
        )
        == 2
    )
    assert "exists already" in capsys.readouterr().err
    assert (
        cli.main(
            [
                "dataset",
                "dsc",
                "--scenario",
                "no-velocity",
                "--seeds",
                "10000",
                "--duration",
                "0.1",
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "cannot act on scenario 'no-velocity'" in capsys.readouterr().err
