"""The report's HTML pages (Jinja templates in ``templates/``): the index, one per scenario, one per policy."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ffarm.environments.registration import is_spatial_kwargs
from ffarm.report.data import Results, Style, policy_configuration
from ffarm.scoring.records import Estimate
from ffarm.scoring.store import slug

REPLAY_SECONDS = 10.0  # a replay plays a whole episode in about this long (s)


@dataclass
class Cell:
    html: Any  # text (escaped) or markupsafe.Markup
    value: float | str | None = None  # the sort key (data-value); None: the text
    text: bool = False  # left-aligned


def _value(estimate: Estimate | None) -> float | None:
    return None if estimate is None else estimate.value


def num(value: Any, digits: int = 3) -> Cell:
    """A number cell (``-`` for unknown), sorted by its value."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return Cell("-", "")
    return Cell(f"{value:.{digits}g}", repr(float(value)))


def interval(ci: Any) -> Cell:
    if not (isinstance(ci, (list, tuple)) and len(ci) == 2 and None not in ci):
        return Cell("-", "")
    return Cell(f"[{ci[0]:.3g}, {ci[1]:.3g}]", repr(float(ci[0])))


def scenario_page(name: str) -> str:
    return f"scenario-{slug(name)}.html"


def policy_page(name: str) -> str:
    return f"policy-{slug(name)}.html"


class Pages:
    """Renders the pages of one report into ``out`` (every page shares ``styles`` and the navigation)."""

    def __init__(self, data: Results, styles: dict[str, Style], out: Path) -> None:
        from jinja2 import Environment, PackageLoader, select_autoescape
        from markupsafe import Markup

        self.data, self.styles, self.out, self.markup = data, styles, out, Markup
        self.env = Environment(
            loader=PackageLoader("ffarm.report", "templates"),
            autoescape=select_autoescape(["html"]),
            trim_blocks=True,
            lstrip_blocks=True,
        )
        self.common = {
            "scenarios": [{"name": s, "page": scenario_page(s)} for s in data.scenario_names],
            "policy_pages": {p: policy_page(p) for p in data.policy_names},
            "styles": styles,
            "version": data.results.version,
            "command": data.results.command,
        }

    def write(self, template: str, page: str, **context: Any) -> Path:
        from ffarm.files import atomic_write

        path = self.out / page
        atomic_write(path, self.env.get_template(template).render(**self.common, **context))
        return path

    def policy_cell(self, name: str) -> Cell:
        colour = self.styles[name].colour if name in self.styles else "#000"
        return Cell(
            self.markup('<span class="swatch" style="background: {}"></span><a href="{}">{}</a>').format(
                colour, policy_page(name), name
            ),
            name,
            True,
        )

    # -- the index --------------------------------------------------------------------------

    def index(self) -> Path:
        tracks = []
        for name, track in self.data.tracks.items():
            scenarios = list(track["scenarios"])
            header = [
                {"label": "rank"},
                {"label": "policy", "text": True},
                {
                    "label": "score",
                    "title": "mean over scenarios of the IQM of p_pos / reference p_pos (lower is better)",
                },
                {"label": "95% interval"},
                {"label": "within budget", "text": True},
                {"label": "coverage", "title": "scenarios run / scenarios of the track"},
                {"label": "failure rate"},
            ] + [{"label": f"energy ratio {s}"} for s in scenarios]
            tracks.append(
                {
                    "name": name,
                    "scenarios": [{"name": s, "page": scenario_page(s)} for s in scenarios],
                    "reference": track.get("reference", "?"),
                    "budget": track.get("energy_budget", "-"),
                    "header": header,
                    "rows": [self.track_row(r, scenarios) for r in track["ranking"]],
                    "unconstrained": [self.track_row(r, scenarios) for r in track.get("unconstrained") or []],
                }
            )
        return self.write(
            "index.html", "index.html", title="ffarm leaderboard", tracks=tracks, policies=self.data.policy_names
        )

    def track_row(self, row: dict[str, Any], scenarios: list[str]) -> dict[str, Any]:
        ran, total = row.get("coverage") or (None, None)
        within = row.get("within_budget")
        ratios = row.get("energy_ratio") or {}
        cells = [
            num(row.get("rank"), 4) if row.get("rank") is not None else Cell("-", ""),
            self.policy_cell(row["policy"]),
            num(row.get("score")),
            interval(row.get("ci")),
            Cell("yes" if within else "no" if within is not None else "-", str(within), True),
            Cell(f"{ran}/{total}", ran / total if ran is not None and total else ""),
            Cell(f"{100 * row['failure_rate']:.1f}%", row["failure_rate"])
            if isinstance(row.get("failure_rate"), (int, float))
            else Cell("-", ""),
        ] + [num(ratios.get(s)) for s in scenarios]
        return {"cells": cells, "cls": "" if within or within is None else "over-budget"}

    # -- a scenario -------------------------------------------------------------------------

    def scenario(self, name: str, pareto: str, errors: str) -> Path:
        record = self.data.results.scenarios[name]
        keys = list(
            dict.fromkeys(k for a in self.data.results.aggregates for k in a.metrics)
        )  # results.json's metric_keys
        header = [
            {"label": "policy", "text": True},
            {"label": "rank"},
            {"label": "failures"},
            {"label": "normalised p_pos"},
        ] + [{"label": k} for k in keys]
        rows = []
        for policy in self.data.policy_names:
            agg = self.data.aggregate(policy, name)
            if agg is None:
                continue
            cells = [
                self.policy_cell(policy),
                num(agg.rank, 4),
                Cell(f"{agg.n_failed}/{agg.n_episodes}", agg.failure_rate),
                num(_value(agg.normalized_p_pos)),
            ]
            for key in keys:
                stat = agg.metrics.get(key)
                mean, half = (None, None) if stat is None else (stat.mean, stat.ci95)
                cell = num(mean)
                if half is not None and mean is not None:
                    cell.html = f"{mean:.3g} ± {half:.2g}"
                cells.append(cell)
            rows.append({"cells": cells})
        track = self.data.track_of(name)
        note = f"track: {track}" if track else "in no track of leaderboard.json"
        seeds = self.data.results.seeds.get(name, [])
        return self.write(
            "scenario.html",
            scenario_page(name),
            title=f"scenario {name}",
            name=name,
            header=header,
            rows=rows,
            description=record.get("description", ""),
            path=record.get("path", ""),
            track_note=note,
            seeds=_seed_text(seeds),
            pareto=pareto,
            errors=errors,
        )

    # -- a policy ---------------------------------------------------------------------------

    def policy(self, name: str, replay: Callable[[str, str, int], dict[str, Any] | None], note: str = "") -> Path:
        description = next(p for p in self.data.results.policies if p["name"] == name)
        where, text = policy_configuration(description)
        header = [
            {"label": "scenario", "text": True},
            {"label": "track", "text": True},
            {"label": "failures"},
            {"label": "mean p_pos (m s)"},
            {"label": "mean energy (V² s)"},
            {"label": "normalised p_pos"},
            {"label": "rank in scenario"},
        ]
        rows, replays = [], []
        for scenario in self.data.scenario_names:
            agg = self.data.aggregate(name, scenario)
            if agg is None:
                continue
            rows.append(
                {
                    "cells": [
                        Cell(
                            self.markup('<a href="{}">{}</a>').format(scenario_page(scenario), scenario), scenario, True
                        ),
                        Cell(self.data.track_of(scenario) or "-", None, True),
                        Cell(f"{agg.n_failed}/{agg.n_episodes}", agg.failure_rate),
                        num(agg.mean("p_pos")),
                        num(agg.mean("energy")),
                        num(_value(agg.normalized_p_pos)),
                        num(agg.rank, 4),
                    ]
                }
            )
            for which, seed in self.data.chosen_seeds(name, scenario).items():
                frames = replay(name, scenario, seed)
                replays.append(self.replay_context(name, scenario, which, seed, frames))
        return self.write(
            "policy.html",
            policy_page(name),
            title=f"policy {name}",
            where=where,
            configuration=text,
            header=header,
            rows=rows,
            replays=replays,
            replay_note=note,
        )

    def replay_context(
        self, policy: str, scenario: str, which: str, seed: int, frames: dict[str, Any] | None
    ) -> dict[str, Any]:
        episode = self.data.episode(policy, scenario, seed)
        assert episode is not None  # a chosen seed's episode (Results.chosen_seeds)
        reason = episode.termination_reason
        context = {
            "scenario": scenario,
            "page": scenario_page(scenario),
            "which": which,
            "seed": seed,
            "failed": episode.metrics.get("failed"),
            "reason": reason,
            "frames": 0,
            "matches": None,
            "json": "{}",
        }
        if frames is None:
            context["reason"] = (
                f"{reason or 'the episode ended'} before its first control period: nothing to replay"
                if episode.steps == 0
                else "a spatial episode: the replay draws the planar robot only"
                if is_spatial_kwargs(self.data.results.scenarios[scenario]["env"])
                else "this policy could not be rebuilt here to rerun the episode"
            )
            return context
        duration = frames["t"][-1] if frames["t"] else 0.0
        payload = {**frames, "colour": self.styles[policy].colour, "speed": max(duration / REPLAY_SECONDS, 0.1)}
        context.update(
            frames=len(frames["base"]),
            matches=frames.get("matches"),
            json=json.dumps(payload, separators=(",", ":")).replace("</", "<\\/"),
        )
        if not frames["base"]:
            context["reason"] = reason or "the episode ran no control period"
        return context


def _seed_text(seeds: list[int]) -> str:
    if len(seeds) > 3 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]} ({len(seeds)})"
    return ", ".join(map(str, seeds))
