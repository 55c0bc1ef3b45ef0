"""The seeds of the benchmark protocol: which seeds are for what, ``--seeds`` parsing, the default run.

## Splits (docs/protocol.md)

| Split | Seeds | Used for |
|-------|-------|----------|
| test | 0 - 9999 | scoring only: the leaderboard; never for training, tuning or choosing anything |
| training | 10000 - 19999 and >= 30000 | training environments, tuning objectives |
| validation | 20000 - 29999 | model selection: checkpoints, hyperparameters, designs |

:func:`check_split` enforces it: ``ffarm train`` refuses a non-validation seed for its
evaluations (checkpoint selection) and derives its training seeds inside the training split.

## ``--seeds``

A list of seeds and inclusive ranges: ``--seeds 5`` is seed 5 alone (every item of a list is
a seed, a bare integer too), ``--seeds 0-49`` the 50 seeds 0 to 49, ``--seeds 3,7,9001-9010``
twelve seeds. (ffarm 0.1 read a bare integer as a count, ``--seeds 5`` = seeds 0-4; it is
now one seed, so that ``--seeds 0`` means seed 0, not no seed.) The default, ``auto``, runs
test seed 0 alone on scenarios that draw nothing at random
(no ``param_spread``, ``joint_angle_noise`` or ``obs_noise``: every seed would give the same
episode) and test seeds ``0 .. AUTO_SEEDS - 1`` on the others. Whatever ``--seeds`` says, a
deterministic scenario runs once, on the first seed given (``ffarm score`` says so).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from ffarm.environments.config import EnvConfig
from ffarm.environments.registration import is_spatial_kwargs
from ffarm.evaluation.errors import UsageError

AUTO_SEEDS = 50  # seeds of a randomized scenario in the default run (deterministic ones run seed 0)
TEST_SEEDS = range(0, 10_000)
TRAINING_SEEDS = range(10_000, 20_000)  # and every seed from TRAINING_FROM on
VALIDATION_SEEDS = range(20_000, 30_000)
TRAINING_FROM = 30_000
SPLITS = ("test", "training", "validation")


def split_of(seed: int) -> str:
    """The protocol's split of a (non-negative) seed: ``"test"``, ``"training"`` or ``"validation"``."""
    if seed < 0:
        raise ValueError(f"seeds are non-negative integers, got {seed}")
    if seed in TEST_SEEDS:
        return "test"
    return "validation" if seed in VALIDATION_SEEDS else "training"


def check_split(seeds: Sequence[int], split: str, what: str) -> None:
    """Raise ``ValueError`` naming ``what`` if a seed is not in ``split`` (e.g. a test seed used to select a model)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    wrong = [s for s in seeds if split_of(s) != split]
    if wrong:
        ranges = {"test": "0-9999", "training": "10000-19999 or >= 30000", "validation": "20000-29999"}
        raise ValueError(
            f"{what}: seed {wrong[0]} is a {split_of(wrong[0])} seed; {what} takes {split} seeds "
            f"({ranges[split]}); test seeds (0-9999) are for scoring only (docs/protocol.md)"
        )


def parse_seeds(text: str, option: str = "--seeds") -> list[int] | None:
    """``"5"`` -> ``[5]``; ``"0-4"`` -> ``[0..4]``; ``"3,7,9001-9010"`` -> those seeds; ``"auto"`` -> ``None``.
    Errors name ``option``, the option the text came from."""
    text = text.strip()
    if text == "auto":
        return None
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise UsageError(
                f"{option}: {part!r} is not a seed or a range; expected a seed (5), a range (0-49), "
                "a list of them (3,7,9001-9010) or 'auto'"
            )
        low, high = int(match[1]), int(match[2] or match[1])
        if high < low:
            raise UsageError(f"{option}: the range {part!r} is empty (write low-high)")
        seeds.extend(range(low, high + 1))
    duplicates = sorted({s for s in seeds if seeds.count(s) > 1})
    if duplicates:
        raise UsageError(f"{option}: seed(s) {', '.join(map(str, duplicates))} given more than once")
    return seeds


def is_stochastic(env_kwargs: Mapping[str, Any]) -> bool:
    """Whether ``reset(seed)`` changes anything (:attr:`ffarm.environments.config.EnvConfig.stochastic`:
    parameter spread, initial-angle or sensor noise; on spatial arguments, :func:`ffarm.evaluation.spatial.is_spatial_stochastic`)."""
    if is_spatial_kwargs(env_kwargs):
        from ffarm.evaluation.spatial import is_spatial_stochastic

        return is_spatial_stochastic(env_kwargs)
    return EnvConfig(**env_kwargs).stochastic


def check_selectable(scenario: Any, what: str) -> None:
    """``ValueError`` naming ``what`` if ``scenario`` (a :class:`ffarm.environments.registration.Scenario`), or a
    member of it when it is a mixture, draws nothing at random: each of its seeds gives the one
    episode that is, for a suite scenario (``paper``), its test episode, so no training or
    validation seed of it is unseen by the test (docs/protocol.md)."""
    for part in scenario.members() or [scenario]:
        if not is_stochastic(part.kwargs):
            where = (
                f"member {part.name!r} of {scenario.name!r}" if part is not scenario else f"scenario {scenario.name!r}"
            )
            raise ValueError(
                f"{what}: {where} draws nothing at random: every seed gives the same episode, its test "
                "episode; use a randomized scenario or member (e.g. paper-spread, or param_spread and "
                "joint_angle_noise in the member's env) (docs/protocol.md)"
            )


def seeds_for(env_kwargs: Mapping[str, Any], seeds: list[int] | None) -> list[int]:
    """The seeds to run on a scenario: ``seeds`` (``None``: the ``auto`` rule); a scenario that draws
    nothing at random runs once, on the first of them (seed 0 by ``auto``): every seed gives the same episode."""
    if not is_stochastic(env_kwargs):
        return [0] if seeds is None else list(seeds[:1])
    return list(range(AUTO_SEEDS)) if seeds is None else list(seeds)


def seed_text(seeds: list[int]) -> str:
    """Compact seed list for the reports: ``[0, 1, 2, 7]`` -> ``"0-2,7"``."""
    runs: list[list[int]] = []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ",".join(str(low) if low == high else f"{low}-{high}" for low, high in runs)


def split_text(seeds: Sequence[int]) -> str:
    """How the reports name the seeds of a run: ``"test seeds"``, or the splits it mixes in (not a test score)."""
    splits = sorted({split_of(s) for s in seeds}, key=SPLITS.index)
    if splits == ["test"]:
        return "test seeds"
    return f"{' and '.join(splits)} seeds: not a test score (docs/protocol.md)"
