"""The leaderboard's statistics and ranking: per (policy, scenario) aggregates, per-scenario and overall ranks.

In each scenario, policies are ordered by failure rate (fewer failed episodes first), then by
mean ``p_pos`` (smaller first); equal keys share a rank. Overall, policies are ordered by their
mean scenario rank, then by their failure rate over all episodes, then by their mean relative
``p_pos`` (a cell's mean over the mean of its scenario's first-ranked policy, averaged over the
scenarios). A failed (terminated) episode keeps the metrics of the part that was run, so
failing early can never improve a rank.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ffarm.evaluation import metrics

RANKING_METRIC = "p_pos"
RANKING_RULE = (f"per scenario by (failure rate, mean {RANKING_METRIC}); overall by (mean scenario rank, "
                f"failure rate, mean {RANKING_METRIC} relative to each scenario's leader)")  # fmt: skip


def _rank_by(keys: dict[str, tuple]) -> dict[str, int]:
    """Competition ranking (1, 2, 2, 4): equal keys share the best rank."""
    return {name: 1 + sum(other < key for other in keys.values()) for name, key in keys.items()}


def _or_inf(value: float | None) -> float:
    return math.inf if value is None else value


def aggregate_results(records: Sequence[dict[str, Any]], policies: Sequence[str],
                      scenarios: Sequence[str]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:  # fmt: skip
    """``(aggregates, leaderboard)``: per (policy, scenario) statistics with their scenario rank,
    and the overall ranking (see the module docstring)."""
    aggregates = []
    for policy in policies:
        for scenario in scenarios:
            episodes = [r for r in records if r["policy"] == policy and r["scenario"] == scenario]
            if not episodes:
                continue
            stats = metrics.aggregate([r["metrics"] for r in episodes])
            aggregates.append({"policy": policy, "scenario": scenario, "n_episodes": len(episodes),
                               "failure_rate": stats["failed"]["mean"], "metrics": stats})  # fmt: skip
    for scenario in scenarios:
        cells = [a for a in aggregates if a["scenario"] == scenario]
        means = {a["policy"]: _or_inf(a["metrics"][RANKING_METRIC]["mean"]) for a in cells}
        ranks = _rank_by({a["policy"]: (a["failure_rate"], means[a["policy"]]) for a in cells})
        leader = means[min(ranks, key=ranks.get)] if cells else math.inf
        for a in cells:
            a["rank"] = ranks[a["policy"]]
            # The tie-break of the overall ranking: this cell's mean p_pos over the scenario leader's.
            a["relative_" + RANKING_METRIC] = 1.0 if means[a["policy"]] == leader else means[a["policy"]] / leader
    rows = []
    for policy in policies:
        cells = [a for a in aggregates if a["policy"] == policy]
        if not cells:
            continue
        failed = [r["metrics"]["failed"] for r in records if r["policy"] == policy]
        rows.append({"policy": policy, "mean_rank": float(np.mean([a["rank"] for a in cells])),
                     "failure_rate": float(np.mean(failed)), "n_episodes": len(failed),
                     "mean_relative_" + RANKING_METRIC: float(np.mean([a["relative_" + RANKING_METRIC] for a in cells]))})  # fmt: skip
    key = ("mean_rank", "failure_rate", "mean_relative_" + RANKING_METRIC)
    overall = _rank_by({row["policy"]: tuple(row[k] for k in key) for row in rows})
    for row in rows:
        row["rank"] = overall[row["policy"]]
    rows.sort(key=lambda row: (row["rank"], policies.index(row["policy"])))
    return aggregates, [{"rank": row.pop("rank"), **row} for row in rows]
