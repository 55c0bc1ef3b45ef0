"""``ffarm dataset``: rollouts of a policy as a Minari dataset (Farama's offline-RL format).

::

    ffarm dataset dsc --scenario uncertain --seeds 10000-10049 --out datasets
    MINARI_DATASETS_PATH=datasets python -c "import minari; print(minari.load_dataset('ffarm/uncertain/dsc-v0'))"

One episode per seed, recorded by Minari's ``DataCollector`` right on the scenario's
environment (``Scenario.make``), under whatever wrappers the policy acts through (a residual's,
an action repeat): the dataset's ``observations`` are the scenario's raw ``Dict`` observations
(noisy, delayed or positions-only if the scenario's sensors are), ``actions`` the env's actions
(the commanded voltages over ``max_voltage``, float64 as the policy computed them), ``rewards``, ``terminations``, ``truncations``, and ``infos`` the true state of
every sample (``state``: ``s = (g, dg, i)``, ``ee_pos``, ``target_pos``: the true end-effector
and desired positions, m; the env's own info, whose keys differ between reset and step, is not
kept). Each episode's ``seed`` is in its metadata, so ``env.reset(seed=...)`` and the actions
replay it exactly (``tests/test_datasets.py``).

Only training seeds (10000-19999, >= 30000) are accepted: a dataset of test seeds would let a
policy learn the episodes it is scored on, one of validation seeds those it is selected on.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ffarm.control.policy import MissingObservation
from ffarm.environments.registration import Scenario
from ffarm.environments.wrappers import action_shape
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.rollout import action_array, target_rows, true_kinematics
from ffarm.evaluation.seeds import check_split
from ffarm.physics import plant
from ffarm.policies.sources import PolicySource

DATA_EXTRA = "pip install 'ffarm[data]'"


def true_state_info(env: Any) -> dict[str, np.ndarray]:
    """What a dataset's ``infos`` hold at one sample: the true state and kinematics of ``env``."""
    base = env.unwrapped
    kinematics = true_kinematics(
        plant.ee_lever(base.plant_params.robot)[None],
        base.state[None],
        target_rows([base.trajectory], np.array([base.time])),
    )[0]
    return {"state": np.array(base.state, dtype=np.float64), "ee_pos": kinematics[0:2], "target_pos": kinematics[4:6]}


def _step_callback():
    from minari import StepDataCallback

    class TrueStateStep(StepDataCallback):
        def __call__(self, env, **kwargs):
            step = super().__call__(env, **kwargs)
            step["info"] = true_state_info(env)
            return step

    return TrueStateStep


def dataset_id(policy: str, scenario: str) -> str:
    """The default id: ``ffarm/<scenario>/<policy>-v0`` (Minari's ``namespace/env/name-vN``)."""
    from ffarm.scoring.store import slug

    return f"ffarm/{slug(scenario)}/{slug(policy)}-v0"


def record_dataset(
    source: PolicySource,
    scenario: Scenario,
    seeds: Sequence[int],
    out: str | Path,
    name: str | None = None,
    overrides: dict[str, Any] | None = None,
) -> Path:
    """Run ``source`` on ``scenario`` once per seed and write the Minari dataset ``name``
    (default :func:`dataset_id`) under the datasets folder ``out``; the dataset's folder.

    ``overrides``: environment arguments replacing the scenario's (e.g. a shorter ``duration``).
    Raises :class:`UsageError` for a seed outside the training seeds, no seeds, a policy that
    cannot act on the scenario's observation, or a dataset that exists already.
    """
    try:
        import minari
    except ImportError as err:
        raise UsageError(f"ffarm dataset needs Minari ({err}); install it with {DATA_EXTRA}") from None
    if not seeds:
        raise UsageError("--seeds: no seeds given")
    try:
        check_split(seeds, "training", "ffarm dataset --seeds")
    except ValueError as err:
        raise UsageError(str(err)) from None
    name = name or dataset_id(source.name, scenario.name)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(out.resolve())  # where Minari writes (and load_dataset reads)
    try:
        if (out / name).exists():
            raise UsageError(
                f"--out {out}: dataset {name!r} exists already ({out / name}); remove it or choose another --out"
            )
        raw = scenario.make(**(overrides or {}))
        box = raw.action_space  # kept in float64: the policy's actions exactly, so that they replay the episode exactly
        assert isinstance(box, gym.spaces.Box)  # a FreeFloatingArm env's
        collector = minari.DataCollector(
            raw,
            step_data_callback=_step_callback(),
            record_infos=True,
            action_space=gym.spaces.Box(box.low.astype(np.float64), box.high.astype(np.float64), box.shape, np.float64),
        )
        try:
            policy, env = source.build(collector)
        except MissingObservation as err:
            raise UsageError(f"policy {source.name!r} cannot act on scenario {scenario.name!r}: {err}") from None
        shape, reset = action_shape(env), getattr(policy, "reset", None)
        for seed in seeds:
            if callable(reset):
                reset()
            obs, _ = env.reset(seed=seed)
            state, first, done = None, True, False
            while not done:
                action, state = policy.predict(obs, state=state, episode_start=np.array([first]), deterministic=True)
                obs, _, terminated, truncated, _ = env.step(action_array(action, shape))
                first, done = False, terminated or truncated
        with warnings.catch_warnings():  # Minari's advice to name an author, an e-mail and a code link
            warnings.simplefilter("ignore", UserWarning)
            collector.create_dataset(
                dataset_id=name,
                algorithm_name=f"ffarm {source.kind} policy {source.name}",
                description=f"{source.name} on ffarm's {scenario.name} scenario ({scenario.description}), "
                f"training seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} episodes)",
                requirements=["ffarm"],
                ref_min_score=0.0,
                ref_max_score=0.0,
            )
        collector.close()
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return out / name
