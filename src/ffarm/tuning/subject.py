"""What a study tunes, its *subject*: the part of :func:`ffarm.tuning.study.tune` that differs between kinds.

:class:`Subject` lists what the study asks of it: the search space and trial 0's values, what
the trials' values depend on (for resuming), the call a trial runs on a backend and what is
kept of its result, the call that confirms a trial on the validation seeds, a trial's
environment steps, and the policy files of the output folder. Two kinds:

* :class:`ControllerSubject` (``ffarm tune BASELINE``): a baseline's gains; a trial is one
  evaluation of the controller with its parameters (:func:`ffarm.tuning.objective.evaluate`);
  the output's ``policy.toml`` holds every parameter (:func:`ffarm.tuning.report.policy_toml`);
* :class:`ffarm.tuning.rl.RLSubject` (``ffarm tune rl:<algo>``): an RL algorithm's
  hyperparameters; a trial is one ``ffarm train`` run, then the same evaluation of its model.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.distributions import BaseDistribution
from optuna.trial import FrozenTrial

from ffarm.control import BaselineConfig
from ffarm.environments.registration import episode_steps
from ffarm.files import Json
from ffarm.policies.sources import POLICY_FILE
from ffarm.tuning import report
from ffarm.tuning.objective import EvalTask, evaluate
from ffarm.tuning.space import search_space, space_json

Call = tuple[Callable[..., Any], tuple[Any, ...]]  # a function and its arguments, for a backend
Report = Callable[[float], None]  # told the fraction of a trial done (local backend only)


def objective_steps(task: EvalTask) -> int:
    """Environment steps (control periods) of ``task``'s episodes, each over its whole horizon."""
    return sum(episode_steps(kwargs) for kwargs in task.scenarios.values()) * len(task.seeds)


class Subject:
    """The interface :func:`ffarm.tuning.study.tune` uses; the defaults suit a subject whose trials leave no files."""

    name: str  # the output's default folder name and the progress bar's label
    space: Mapping[str, BaseDistribution]  # the searched parameters, in the table's order
    search: Json  # the [search] table as written (tune.json)

    def defaults(self) -> Json:
        """Trial 0's values: the untuned configuration's own values of the searched parameters."""
        raise NotImplementedError

    def identity(self) -> Json:
        """What the trials' values depend on besides the scenarios, seeds, references and sampler (JSON)."""
        raise NotImplementedError

    def describe(self, task: EvalTask) -> Json:
        """``tune.json``'s ``baseline``: ``name``, ``search_table`` (where the ranges are), ``trial`` (what one
        runs) and an optional ``note`` for the README."""
        raise NotImplementedError

    def opened(self, out: Path, study: optuna.Study) -> None:
        """Called once the study is open (and its unfinished trials marked FAIL)."""

    def trial_call(
        self, out: Path, number: int, params: Json, task: EvalTask, reference: Any, progress: Report | None
    ) -> Call:
        """The call of trial ``number`` with ``params``; it returns :func:`ffarm.tuning.objective.evaluate`'s dict
        (and may tell ``progress``, when given, the fraction of the trial done)."""
        raise NotImplementedError

    def kept(self, out: Path, number: int, result: Json) -> Json:
        """Store what trial ``number`` made besides its numbers; the numbers, for the study."""
        return result

    def validation_call(self, out: Path, trial: FrozenTrial, task: EvalTask, reference: Any) -> Call:
        """The call that evaluates ``trial``'s result on the validation ``task``."""
        raise NotImplementedError

    def env_steps(self, task: EvalTask, trial: FrozenTrial) -> int:
        """Environment steps (control periods) ``trial`` simulated: its evaluation's episodes."""
        return objective_steps(task)

    def budget(self, trials: Sequence[FrozenTrial]) -> Json:
        """The kind's own entries of ``tune.json``'s budget."""
        return {}

    def parameters(self, out: Path, trial: FrozenTrial) -> Json:
        """Every parameter of ``trial`` (the searched ones and the fixed ones): ``tune.json``'s ``parameters``."""
        raise NotImplementedError

    def policy_files(self, out: Path, summary: Json) -> dict[str, str | bytes]:
        """The output folder's policy (``policy.toml`` and what it loads) for ``summary``'s best trial."""
        raise NotImplementedError


class ControllerSubject(Subject):
    """A baseline config's ``[search]`` ranges (:func:`ffarm.tuning.space.search_space`); raises
    :class:`ffarm.tuning.space.SearchSpaceError` for a bad table."""

    def __init__(self, config: BaselineConfig) -> None:
        self.config, self.name, self.search = config, config.name, config.search
        self.space = search_space(config)

    def defaults(self) -> Json:
        return {name: float(self.config.parameters()[name]) for name in self.space}

    def identity(self) -> Json:
        return {
            "controller": self.config.controller,
            "parameters": self.config.parameters(),
            "search_space": space_json(self.space),
        }

    def describe(self, task: EvalTask) -> Json:
        config = self.config
        return {
            "name": config.name,
            "controller": config.controller,
            "path": config.path,
            "search_table": f"the `{config.search_table}` table of `{config.name}`",
            "trial": f"{task.episodes} episodes ({objective_steps(task):,} environment steps)",
        }

    def trial_call(
        self, out: Path, number: int, params: Json, task: EvalTask, reference: Any, progress: Report | None
    ) -> Call:
        return evaluate, (self.config.controller, {**self.config.parameters(), **params}, task, reference)

    def validation_call(self, out: Path, trial: FrozenTrial, task: EvalTask, reference: Any) -> Call:
        return self.trial_call(out, trial.number, trial.params, task, reference, None)

    def parameters(self, out: Path, trial: FrozenTrial) -> Json:
        return {**self.config.parameters(), **trial.params}

    def policy_files(self, out: Path, summary: Json) -> dict[str, str | bytes]:
        return {POLICY_FILE: report.policy_toml(summary)}
