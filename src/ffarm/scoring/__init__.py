"""Scoring: ``ffarm score``'s pipeline, its episode store, the ranking and its reports.

* :mod:`~ffarm.scoring.store`: episode tasks, their files, resuming, the code fingerprint;
* :mod:`~ffarm.scoring.tracks`: the leaderboard's tracks and their actuation budget;
* :mod:`~ffarm.scoring.ranking`: aggregates per (policy, scenario), normalised scores and the ranking;
* :mod:`~ffarm.scoring.leaderboard`: the ranking per track, ``leaderboard.json`` and the headline;
* :mod:`~ffarm.scoring.report`: ``results.json``, ``results.csv``, ``leaderboard.md``;
* :mod:`~ffarm.scoring.plots`: the plots, with the Pareto plot (tracking vs energy);
* :mod:`~ffarm.scoring.feasibility`: ``ffarm check-task``'s feasibility check of a scenario;
* :mod:`~ffarm.scoring.pipeline`: a whole run (:func:`score`), its batches as jobs of :mod:`ffarm.jobs` (here, in
  worker processes or as Ray tasks).
"""

from ffarm.scoring.pipeline import score
from ffarm.scoring.store import EpisodeOutcome, code_fingerprint, run_episode

__all__ = ["EpisodeOutcome", "code_fingerprint", "run_episode", "score"]
