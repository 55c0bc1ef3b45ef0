"""rl-baselines3-zoo's hyperparameters for ffarm's environments: ``--conf-file ffarm.learning.zoo.<algo>``.

::

    python -m rl_zoo3.train --algo ppo --env FreeFloatingArm-v0 --gym-packages ffarm --conf-file ffarm.learning.zoo.ppo

The zoo reads a ``--conf-file`` that is not a ``.yml`` or ``.py`` path as a module and takes
its ``hyperparams`` dict (one entry per environment id). :mod:`ffarm.learning.zoo.ppo`,
``.sac`` and ``.td3`` hold the tables of ``baselines/zoo/<algo>.yml`` (readable with the zoo
installed, which brings PyYAML), one entry per registered scenario id, so the command works
from any install, a wheel included. Without a ffarm file the zoo picks ``MlpPolicy``, which SB3
refuses for the Dict observation.
"""

from __future__ import annotations

import copy
from pathlib import Path

from ffarm.files import Json, data_dir

ZOO_ALGORITHMS = ("ppo", "sac", "td3")


def zoo_file(algo: str) -> Path:
    """``baselines/zoo/<algo>.yml`` (inside the package in a wheel)."""
    if algo not in ZOO_ALGORITHMS:
        raise ValueError(f"algo must be one of {', '.join(ZOO_ALGORITHMS)}, got {algo!r}")
    return data_dir("baselines") / "zoo" / f"{algo}.yml"


def load(algo: str) -> dict[str, Json]:
    """The zoo's ``hyperparams`` for ``algo``: the file's entries, and its ``default`` entry for
    every registered ffarm environment id that the file does not name."""
    import gymnasium as gym
    import yaml

    table = yaml.safe_load(zoo_file(algo).read_text())
    ids = [name for name, spec in gym.registry.items() if str(spec.entry_point).startswith("ffarm.")]
    return {**{name: copy.deepcopy(table["default"]) for name in ids}, **table}
