#!/usr/bin/env python
"""How far two ``ffarm score`` runs' numbers are apart: ``python scripts/compare_results.py NEW/results.json OLD/results.json``.

Per policy: how many episode metrics differ and the largest relative difference (with where);
episodes whose length or ending differ; per track of the two ``leaderboard.json`` beside them,
whether the ranking is the same and the largest relative change of a score. docs/protocol.md
quotes its output for the batched learned policies.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def _episodes(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    return {(e["policy"], e["scenario"], e["seed"]): e for e in json.loads(path.read_text())["episodes"]}


def _relative(a: Any, b: Any) -> float:
    if a == b:
        return 0.0
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return abs(a - b) / max(abs(b), 1e-300)
    return float("inf")


def compare(new: Path, old: Path) -> list[str]:
    a, b = _episodes(new), _episodes(old)
    lines = [f"episodes: {len(a)} new, {len(b)} old, {len(set(a) & set(b))} in both"]
    worst: dict[str, tuple[int, float, str]] = {}
    ends: dict[str, int] = {}
    for key in sorted(set(a) & set(b)):
        ea, eb = a[key], b[key]
        n, top, where = worst.get(key[0], (0, 0.0, ""))
        for metric, value in ea["metrics"].items():
            r = _relative(value, eb["metrics"].get(metric))
            n += r > 0
            if r > top:
                top, where = r, f"{key[1]} seed {key[2]} {metric}: {value!r} against {eb['metrics'].get(metric)!r}"
        worst[key[0]] = (n, top, where)
        if (ea["steps"], ea["termination_reason"]) != (eb["steps"], eb["termination_reason"]):
            ends[key[0]] = ends.get(key[0], 0) + 1
    for policy, (n, top, where) in sorted(worst.items()):
        if not n:
            lines.append(f"{policy}: every metric identical")
        else:
            ended = f"; {ends[policy]} episode(s) end at another period" if policy in ends else ""
            lines.append(f"{policy}: {n} metric(s) differ, at most {top:.2g} relative ({where}){ended}")
    try:
        boards = [json.loads((p.parent / "leaderboard.json").read_text())["tracks"] for p in (new, old)]
    except (OSError, ValueError, KeyError):
        return lines
    for name, track in boards[0].items():
        other = boards[1].get(name, {})
        rows = {r["policy"]: r for r in other.get("ranking", [])}
        same = [(r["policy"], r["rank"]) for r in track["ranking"]] == [
            (r["policy"], r["rank"]) for r in other.get("ranking", [])
        ]
        change = max(
            (_relative(r["score"], rows[r["policy"]]["score"]) for r in track["ranking"] if r["policy"] in rows),
            default=0.0,
        )
        lines.append(
            f"track {name}: {'same' if same else 'another'} ranking, scores at most {change:.2g} relative apart"
        )
    return lines


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__.splitlines()[0])
    print("\n".join(compare(Path(sys.argv[1]), Path(sys.argv[2]))))
