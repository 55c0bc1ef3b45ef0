"""Evaluation: the one episode loop, its batched twin, the metrics and the statistics.

* :mod:`~ffarm.evaluation.metrics`: episode signals, the quadrature, per-episode metrics, aggregates;
* :mod:`~ffarm.evaluation.rollout`: the episode loop (scoring, reproduction, training evaluations);
* :mod:`~ffarm.evaluation.batched`: the same loop over the seeds of one scenario as one vector env (scoring);
* :mod:`~ffarm.evaluation.inference`: SB3 models over a batch, one forward per control period;
* :mod:`~ffarm.evaluation.run_control`: deadlines and interrupts of an episode loop;
* :mod:`~ffarm.evaluation.seeds`: ``--seeds``, the protocol's seed splits and the ``auto`` rule;
* :mod:`~ffarm.evaluation.statistics`: interquartile mean, probability of improvement, stratified bootstrap, Pareto front;
* :mod:`~ffarm.evaluation.errors`: the exceptions behind the command line's exit statuses.

Policies are resolved in :mod:`ffarm.policies`; ``ffarm score``'s pipeline, store and reports are
:mod:`ffarm.scoring`.
"""

from ffarm.evaluation.errors import EvaluationError, UsageError
from ffarm.evaluation.metrics import (
    METRIC_KEYS,
    EpisodeSignals,
    aggregate,
    episode_metrics,
    integral,
    p_pos,
    p_velo,
    window,
)
from ffarm.evaluation.rollout import Episode, make_env, rollout
from ffarm.evaluation.seeds import parse_seeds

__all__ = [
    "METRIC_KEYS",
    "Episode",
    "EpisodeSignals",
    "EvaluationError",
    "UsageError",
    "aggregate",
    "episode_metrics",
    "integral",
    "make_env",
    "p_pos",
    "p_velo",
    "parse_seeds",
    "rollout",
    "window",
]
