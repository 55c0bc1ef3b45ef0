"""A ``leaderboard.json`` of the schema ``ffarm score`` writes (issue 22), built here from a
results folder's ``results.json``, for the report's tests until ``ffarm score`` writes one.

A track's score is the mean over its scenarios of the cells' normalised ``p_pos`` (the
ranking's statistic), its interval the mean of the cells' interval bounds (a stand-in for the
ranking's stratified bootstrap over the track); the report only displays them.
"""

from __future__ import annotations

import json
from pathlib import Path

TRACK_SCENARIOS = {"output-feedback": ("no-velocity",), "hardware": ("realistic",)}  # every other scenario: state
BUDGET = 2.0


def write_leaderboard(folder: Path, extra_keys: bool = True) -> Path:
    results = json.loads((folder / "results.json").read_text())
    aggregates = {(a["policy"], a["scenario"]): a for a in results["aggregates"]}
    tracks: dict[str, list[str]] = {}
    for scenario in results["scenarios"]:
        track = next((t for t, names in TRACK_SCENARIOS.items() if scenario in names), "state")
        tracks.setdefault(track, []).append(scenario)
    board = {"tracks": {}, **({"schema": 1, "note": "extra keys the report ignores"} if extra_keys else {})}
    for track, scenarios in tracks.items():
        reference = results["ranking"]["scenario_references"].get(scenarios[0], results["ranking"]["reference"])
        rows = []
        for policy in (p["name"] for p in results["policies"]):
            cells = [aggregates[policy, s] for s in scenarios if (policy, s) in aggregates]
            ran = [a for a in cells if not all(str(e.get("termination_reason") or "").startswith("cannot run")
                                               for e in results["episodes"] if (e["policy"], e["scenario"]) == (policy, a["scenario"]))]  # fmt: skip
            values = [a["normalized_p_pos"]["value"] for a in cells]
            ratios = {a["scenario"]: a["metrics"]["energy"]["mean"] / max(aggregates[reference, a["scenario"]]["metrics"]["energy"]["mean"], 1e-12)
                      for a in cells}  # fmt: skip
            bounds = [a["normalized_p_pos"]["ci95"] or [a["normalized_p_pos"]["value"]] * 2 for a in cells]
            rows.append({"policy": policy, "score": sum(values) / len(values),
                         "ci": [sum(b[0] for b in bounds) / len(bounds), sum(b[1] for b in bounds) / len(bounds)],
                         "within_budget": all(r <= BUDGET for r in ratios.values()), "coverage": [len(ran), len(scenarios)],
                         "energy_ratio": ratios, "failure_rate": sum(a["failure_rate"] for a in cells) / len(cells),
                         "extra": "ignored"})  # fmt: skip
        unconstrained = sorted(rows, key=lambda r: r["score"])
        ranked = [r for r in unconstrained if r["within_budget"]] + [r for r in unconstrained if not r["within_budget"]]
        ranking = [{**r, "rank": i + 1 if r["within_budget"] else None} for i, r in enumerate(ranked)]
        board["tracks"][track] = {"scenarios": scenarios, "reference": reference, "energy_budget": BUDGET,
                                  "ranking": ranking, "unconstrained": [{**r, "rank": i + 1} for i, r in enumerate(unconstrained)]}  # fmt: skip
    path = folder / "leaderboard.json"
    path.write_text(json.dumps(board, indent=1))
    return path
