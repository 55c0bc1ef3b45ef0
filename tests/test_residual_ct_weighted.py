"""The shipped ``residual-ct-weighted`` (baselines/residual-ct-weighted/README.md): residual-ct's PPO
velocity residual on the tuned computed torque with its authority kept all episode, no clock input,
trained on ``envs/train-mix-hard.toml`` (``tumbling`` and ``figure8`` weighted up). On validation
episodes it beats its base by more than 10% on the paper's circle and by less on ``tumbling``, where
the energy budget leaves it almost no room."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm.environments.registration import load_scenario
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.metrics import episode_metrics
from ffarm.files import data_dir
from ffarm.policies.sources import resolve_policy

NAME, BASE = "residual-ct-weighted", "computed-torque-tuned"
SEEDS = range(20000, 20004)  # validation seeds


def test_its_base_is_the_tuned_computed_torque_with_the_authority_kept_and_no_clock() -> None:
    folder = data_dir("baselines") / NAME
    residual = tomllib.loads((folder / "policy.toml").read_text())["wrappers"][0]["kwargs"]
    tuned = tomllib.loads((data_dir("baselines") / BASE / "policy.toml").read_text())["options"]
    assert residual["base"] == tuned.pop("controller") == "computed-torque"
    assert residual["base_kwargs"] == tuned
    horizon = load_scenario("tumbling").kwargs["duration"]
    assert residual["fade_out"][0] >= horizon and residual["include_time"] is False
    assert '"scenario": "train-mix-hard"' in (folder / "metadata.json").read_text()


def test_its_training_mixture_is_train_mix_with_tumbling_and_figure8_weighted_up() -> None:
    def weights(spec: str) -> dict[str, float]:
        return {member["name"]: member["weight"] for member in load_scenario(spec).kwargs["mixture"]}

    hard, mix = weights("envs/train-mix-hard.toml"), weights("train-mix")
    assert hard.keys() == mix.keys()
    assert max(hard, key=hard.__getitem__) == "tumbling" and hard["figure8"] > mix["figure8"]
    assert {k: v for k, v in hard.items() if k not in ("tumbling", "figure8")} == {
        k: v for k, v in mix.items() if k not in ("tumbling", "figure8")
    }


@pytest.mark.parametrize(("scenario", "low", "high"), [("paper-spread", 0.8, 0.9), ("tumbling", 0.9, 1.0)])
def test_it_beats_its_base_by_over_ten_percent_on_the_circle_and_by_less_on_tumbling(
    scenario: str, low: float, high: float
) -> None:
    """Measured on these seeds: p_pos / computed-torque-tuned's 0.851-0.889 (paper-spread), 0.948-0.967
    (tumbling); test seeds 0-49: IQM 0.867 and 0.952."""
    kwargs = load_scenario(scenario).kwargs
    learned, base = (run_episodes(resolve_policy(name).build, kwargs, SEEDS) for name in (NAME, BASE))
    assert not any(episode.signals.failed for episode in learned)
    ratios = np.array(
        [episode_metrics(a.signals)["p_pos"] / episode_metrics(b.signals)["p_pos"] for a, b in zip(learned, base)]
    )
    assert np.all((low < ratios) & (ratios < high)), ratios
