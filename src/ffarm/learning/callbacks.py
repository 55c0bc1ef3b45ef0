"""The periodic evaluations and the checkpoints of a training run (SB3 callbacks).

An evaluation runs the agent deterministically on the same held-out episodes every time
(validation seeds ``EVAL_SEED + j``, the scenario's full horizon, the training reward
weights), all seeds as one batch (:func:`ffarm.evaluation.batched.run_episodes`, the numbers of
:func:`ffarm.evaluation.rollout.rollout`), with the training wrappers around the environment,
and records per episode what :mod:`ffarm.evaluation.metrics` computes for ``ffarm score``: the
return, ``p_pos`` (m s), the energy (V^2 s) and whether it failed. The callbacks subclass SB3's
public ``BaseCallback`` and use only its hooks (``_on_training_start``, ``_on_step``) and
attributes (``model``, ``n_calls``, ``logger``).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.evaluation import episode_metrics
from ffarm.evaluation.batched import run_episodes
from ffarm.evaluation.rollout import Build, SupportsPredict
from ffarm.files import Json, Kwargs, atomic_write, json_bytes
from ffarm.policies import apply_wrappers

KEEP_BUFFERS = 2  # replay buffers kept: the newest checkpoint's and the previous one's


def _steps_of(path: Path) -> int:
    """The timestep count in a checkpoint file's name (``model_replay_buffer_<steps>_steps.pkl``)."""
    match = re.search(r"_(\d+)_steps\.", path.name)
    return int(match[1]) if match else -1


def save_model(model: Any, path: Path) -> None:
    """``model.save`` to ``path`` (a ``.zip``) atomically."""
    atomic_write(path, model.save)


def evaluate(build: Build, env_kwargs: Kwargs, seeds: Sequence[int]) -> Json:
    """One episode of ``build``'s policy per seed: the mean return and, per episode, ``p_pos``
    (m s), energy (V^2 s) and failure."""
    episodes = [episode_metrics(episode.signals) for episode in run_episodes(build, env_kwargs, seeds)]
    return {
        "mean_reward": float(np.mean([e["return"] for e in episodes])),
        "p_pos": [e["p_pos"] for e in episodes],
        "energy": [e["energy"] for e in episodes],
        "failed": [e["failed"] for e in episodes],
    }


def ratios(entry: Json, reference: Json) -> dict[str, float]:
    """An evaluation against the base alone on the same seeds: ``p_pos_ratio``, the mean over
    episodes of ``p_pos`` over the reference's on the same seed (the leaderboard's per-episode
    normalisation), and ``energy_ratio``, the median energy over the reference's (as ``ffarm seeds``)."""
    p_pos = float(np.mean(np.divide(entry["p_pos"], reference["p_pos"])))
    ref_energy = float(np.median(reference["energy"]))
    return {
        "p_pos_ratio": p_pos,
        "energy_ratio": float(np.median(entry["energy"])) / ref_energy if ref_energy else math.nan,
    }


def model_build(model: Any, chain: Sequence[tuple[str, Kwargs]]) -> Build:
    """The ``build`` of :func:`ffarm.evaluation.rollout.rollout` for an SB3 model acting through ``chain``."""
    return lambda env: (model, apply_wrappers(env, chain))


def base_build(base: str, base_kwargs: Kwargs | None = None) -> Build:
    """The ``build`` of the shipped baseline ``base`` (with ``base_kwargs`` over its gains) alone, on the raw observation."""
    from ffarm.control import make_baseline

    def build(env: gym.Env) -> tuple[SupportsPredict, gym.Env]:
        core = env.unwrapped
        if hasattr(core, "nominal_plant"):  # FreeFloatingArm3D-v0: the spatial controller of that name
            from ffarm.control.spatial import make_spatial_baseline

            return make_spatial_baseline(base, core, **(base_kwargs or {})), env
        assert isinstance(core, FreeFloatingArmEnv)  # the scenario's environment
        return make_baseline(base, core.nominal_model, **(base_kwargs or {})), env

    return build


class Evaluations:
    """The evaluation history of a run: ``evaluate(model)`` adds one entry (``timesteps``,
    ``mean_reward``, per-episode ``p_pos``, ``energy``, ``failed``, ``wall_time``: the
    evaluation's s, ``elapsed``: s since this object was made, i.e. since the run (or its
    resumed segment) started, for learning curves against wall time), saves the
    model to ``best_path`` when its mean return is the best so far, and rewrites ``log_file``
    atomically. ``reference`` is the base controller alone on the same episodes; when it is not
    given, the evaluation at timestep 0 becomes it (a zero-initialized residual agent is the
    base alone)."""

    def __init__(
        self,
        episodes: Callable[[Any], Json],
        log_file: Path,
        best_path: Path,
        history: Sequence[Json] = (),
        reference: Json | None = None,
        base_name: str = "base",
    ) -> None:
        self.episodes, self.log_file, self.best_path = episodes, log_file, best_path
        self.history = list(history)
        self.reference, self.base_name = reference, base_name
        self.best_mean_reward = max((h["mean_reward"] for h in self.history), default=-math.inf)
        self.started = time.perf_counter()

    def evaluate(self, model: Any) -> Json:
        start = time.perf_counter()
        results = self.episodes(model)
        entry = {
            "timesteps": int(model.num_timesteps),
            **results,
            "wall_time": time.perf_counter() - start,
            "elapsed": time.perf_counter() - self.started,
        }
        self.history = [h for h in self.history if h["timesteps"] != entry["timesteps"]] + [entry]
        if self.reference is None and entry["timesteps"] == 0:
            self.reference = {
                "policy": self.base_name,
                **{k: entry[k] for k in ("mean_reward", "p_pos", "energy", "failed")},
            }
        if entry["mean_reward"] > self.best_mean_reward:
            self.best_mean_reward = entry["mean_reward"]
            save_model(model, self.best_path)
        atomic_write(self.log_file, json_bytes({"reference": self.reference, "evaluations": self.history}))
        return entry


class EvaluationCallback(BaseCallback):
    """Runs :meth:`Evaluations.evaluate` every ``eval_freq`` calls (``eval_freq * n_envs`` agent
    steps), and once before the first step of a fresh run, and logs the means to SB3's logger."""

    def __init__(self, evaluations: Evaluations, eval_freq: int) -> None:
        super().__init__(verbose=0)
        self.evaluations, self.eval_freq = evaluations, eval_freq

    def _evaluate(self) -> None:
        entry = self.evaluations.evaluate(self.model)
        self.logger.record("eval/mean_reward", entry["mean_reward"])
        for key in ("p_pos", "energy"):
            self.logger.record(f"eval/{key}", float(np.mean(entry[key])))
        self.logger.record("eval/failure_rate", float(np.mean(entry["failed"])))
        reference = self.evaluations.reference  # the base alone on the same episodes (None before it is known)
        if reference is not None:
            for key, value in ratios(entry, reference).items():
                self.logger.record(f"eval/{key}", value)
        # as SB3's EvalCallback: each evaluation at its own step (else the next overwrites it)
        self.logger.dump(self.num_timesteps)

    def _on_training_start(self) -> None:
        if self.model.num_timesteps == 0 and not self.evaluations.history:
            self._evaluate()

    def _on_step(self) -> bool:
        if self.n_calls % self.eval_freq == 0:
            self._evaluate()
        return True


class AtomicCheckpointCallback(BaseCallback):
    """Saves ``DIR/model_<steps>_steps.zip`` every ``save_freq`` calls (``save_freq * n_envs``
    agent steps) and, off-policy, the replay buffer ``DIR/model_replay_buffer_<steps>_steps.pkl``
    before it: each file through a temporary one, the model last, so that a listed model marks a
    complete checkpoint. Only the :data:`KEEP_BUFFERS` newest replay buffers are kept (each holds
    the whole preallocated buffer): the previous checkpoint stays complete, for ``--resume`` to
    fall back on when the newest does not load (:func:`ffarm.learning.training.load_checkpoint`)."""

    def __init__(self, save_freq: int, directory: Path, save_replay_buffer: bool) -> None:
        super().__init__(verbose=0)
        self.save_freq, self.directory, self.save_replay_buffer = save_freq, Path(directory), save_replay_buffer

    def save_now(self, model: Any) -> None:
        steps = int(model.num_timesteps)
        buffer = self.directory / f"model_replay_buffer_{steps}_steps.pkl"
        if self.save_replay_buffer and getattr(model, "replay_buffer", None) is not None:
            atomic_write(buffer, model.save_replay_buffer)
        save_model(model, self.directory / f"model_{steps}_steps.zip")
        buffers = sorted(self.directory.glob("model_replay_buffer_*_steps.pkl"), key=_steps_of, reverse=True)
        for old in buffers[KEEP_BUFFERS:]:
            old.unlink()

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            self.save_now(self.model)
        return True
