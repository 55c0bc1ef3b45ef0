"""Behaviour cloning of the DSC from a Minari dataset, scored with ``ffarm score``.

::

    python examples/behaviour_cloning.py --out runs/bc                 # dataset, training, policy.toml
    ffarm score --policies runs/bc,dsc --out runs/bc/score             # the leaderboard's scenarios

1. ``ffarm dataset``'s recorder (:func:`ffarm.datasets.record_dataset`) writes the DSC's
   rollouts on ``uncertain``'s training seeds as a Minari dataset in ``OUT/datasets``;
2. ``minari.load_dataset`` reads it back; the observations go through ffarm's flat view
   (:class:`ffarm.environments.wrappers.FlatObservation`, 25 features of order one);
3. the deterministic action (the Gaussian's mean) of an SB3 ``MlpPolicy`` is fitted to the
   DSC's actions by mean squared error (plain supervised learning: no environment step), and
   saved as an SB3 model with a ``policy.toml`` naming the same flat view, so that
   ``ffarm score`` loads it like any learned policy.

The clone sees only what the DSC saw at each step and not the DSC's internal (adaptive) state,
and its errors compound along an episode: the score shows how far that gets.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

POLICY_TOML = """description = "behaviour cloning of the DSC on {scenario} (examples/behaviour_cloning.py): {episodes} episodes, {epochs} epochs"
loader = "sb3"
model = "model.zip"
algorithm = "PPO"

[[wrappers]]
target = "ffarm.environments.wrappers:FlatObservation"
kwargs = {{}}
"""


def record(out: Path, scenario_name: str, seeds: list[int], duration: float | None) -> str:
    """The DSC's dataset (recorded once; a rerun reuses it); its id."""
    from ffarm.datasets import dataset_id, record_dataset
    from ffarm.policies.sources import resolve_policy
    from ffarm.scoring.pipeline import resolve_scenarios

    name = dataset_id("dsc", scenario_name)
    if not (out / name).exists():
        (scenario,) = resolve_scenarios([scenario_name])
        record_dataset(
            resolve_policy("dsc"), scenario, seeds, out, overrides={} if duration is None else {"duration": duration}
        )
    return name


def samples(datasets: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(X, Y)``: the flat observation before each step and the action taken, over every episode."""
    import minari

    from ffarm.environments.wrappers import flatten_observation

    os.environ["MINARI_DATASETS_PATH"] = str(datasets.resolve())
    xs, ys = [], []
    for episode in minari.load_dataset(name).iterate_episodes():
        xs.append(flatten_observation({key: value[:-1] for key, value in episode.observations.items()}))
        ys.append(episode.actions.astype(np.float32))
    return np.concatenate(xs), np.concatenate(ys)


def clone(x: np.ndarray, y: np.ndarray, scenario_name: str, epochs: int, seed: int = 0) -> tuple[object, list[float]]:
    """An SB3 PPO model whose deterministic action fits ``y`` from ``x``; the loss (MSE) of each epoch."""
    import torch
    from stable_baselines3 import PPO

    from ffarm.environments.wrappers import FlatObservation
    from ffarm.scoring.pipeline import resolve_scenarios

    (scenario,) = resolve_scenarios([scenario_name])
    torch.manual_seed(seed)
    model = PPO(
        "MlpPolicy", FlatObservation(scenario.make()), policy_kwargs={"net_arch": [128, 128]}, seed=seed, device="cpu"
    )
    policy = model.policy
    optimiser = torch.optim.Adam(policy.parameters(), lr=1e-3)
    inputs, targets = torch.as_tensor(x), torch.as_tensor(y)
    generator = torch.Generator().manual_seed(seed)
    losses = []
    for _ in range(epochs):
        total = 0.0
        for batch in torch.randperm(len(inputs), generator=generator).split(256):
            mean = policy.get_distribution(inputs[batch]).distribution.mean
            loss = torch.nn.functional.mse_loss(mean, targets[batch])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
        losses.append(total / len(inputs))
    return model, losses


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path, help="folder: datasets/, model.zip, policy.toml")
    parser.add_argument("--scenario", default="uncertain")
    parser.add_argument("--seeds", default="10000-10019", help="training seeds of the dataset (default: %(default)s)")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--duration", type=float, default=None, help="shorter episodes, for a quick check")
    args = parser.parse_args(argv)

    from ffarm.evaluation.seeds import parse_seeds
    from ffarm.files import atomic_write

    seeds = parse_seeds(args.seeds)
    name = record(args.out / "datasets", args.scenario, seeds, args.duration)
    x, y = samples(args.out / "datasets", name)
    model, losses = clone(x, y, args.scenario, args.epochs)
    baseline = float(np.mean((y - y.mean(axis=0)) ** 2))
    print(
        f"{len(x)} samples of {len(seeds)} episodes; MSE of the mean action {baseline:.3g}, "
        f"of the clone after {args.epochs} epochs {losses[-1]:.3g}"
    )
    atomic_write(args.out / "model.zip", model.save)
    atomic_write(
        args.out / "policy.toml", POLICY_TOML.format(scenario=args.scenario, episodes=len(seeds), epochs=args.epochs)
    )
    print(
        f"wrote {args.out / 'policy.toml'}; score it with: ffarm score --policies {args.out},dsc --out {args.out / 'score'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
