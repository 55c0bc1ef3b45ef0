"""``ffarm report RESULTS_DIR``: a static HTML site of a scoring run, in ``RESULTS_DIR/report/``.

The site opens from disk with no network: its script and style are files shipped in this
package (``static/``), copied beside the pages; the plots are SVG files (matplotlib,
:mod:`ffarm.report.figures` says why). It reads what ``ffarm score`` wrote:

- ``leaderboard.json`` (its ``tracks``: per track ``scenarios``, ``reference``, ``energy_budget``,
  ``ranking`` and ``unconstrained`` rows of ``policy``, ``rank``, ``score``, ``ci``,
  ``within_budget``, ``coverage``, ``energy_ratio``, ``failure_rate``; other keys are ignored)
  for the index: one sortable table per track;
- ``results.json`` for the scenario pages (description, every metric, the Pareto plot with the
  track's energy budget, the error against time from the stored series in ``episodes/``) and the
  policy pages (configuration, cells, replays: :mod:`ffarm.report.replay`).

Every plot and page draws each policy in one colour and marker (:func:`ffarm.report.data.styles`).
Pages: ``index.html``, ``scenario-<name>.html``, ``policy-<name>.html``; plots in ``plots/``;
replays cached in ``replays/``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from ffarm.policies.sources import PolicySource
from ffarm.report.data import ReportError, Results, styles
from ffarm.report.replay import ReplayTask, run_replays
from ffarm.scoring.plots import PLOTS
from ffarm.scoring.store import episode_key

__all__ = ["ReportError", "build_report"]


def replay_task(data: Results, policy: str, scenario: str, seed: int) -> ReplayTask:
    """The replay of one stored episode: its policy rebuilt from ``results.json``'s description."""
    description = next(p for p in data.results.policies if p["name"] == policy)
    source = PolicySource(
        **{k: description[k] for k in ("name", "kind", "target", "algorithm", "fingerprint") if k in description}
    )
    stored = data.series(policy, scenario, seed)
    return ReplayTask(
        episode_key(policy, scenario, seed),
        None if (record := data.record(policy, scenario, seed)) is None else record.config_hash,
        source,
        data.results.scenarios[scenario]["env"],
        seed,
        None if stored is None else stored["ee_pos"],
    )


def build_report(
    results_dir: str | Path,
    log: Callable[[str], None] = lambda message: None,
    replays: bool = True,
    workers: int | None = None,
    pngs: bool = False,
) -> Path:
    """Write the site of ``results_dir`` into ``results_dir/report``; the index's path.

    ``replays=False`` skips rerunning episodes (the policy pages then say so); ``workers``:
    processes drawing the plots and rerunning the episodes not replayed yet (default: the number
    of CPUs; nothing drawn or replayed depends on it); ``pngs``: also draw ``ffarm score``'s PNG
    plots (:data:`ffarm.scoring.plots.PLOTS`) into ``results_dir``, in the processes that draw the
    report's (how ``ffarm score`` builds both at once). Raises
    :class:`ReportError` when ``results.json`` or ``leaderboard.json`` is missing or malformed,
    and :class:`ImportError` without matplotlib or Jinja (the ``report`` extra).
    """
    from ffarm.report import figures
    from ffarm.report.pages import Pages, scenario_page

    data = Results.load(results_dir)
    workers = (os.cpu_count() or 1) if workers is None else workers
    out = data.folder / "report"
    (out / "plots").mkdir(parents=True, exist_ok=True)
    static = resources.files("ffarm.report") / "static"
    for name in ("report.js", "report.css"):
        shutil.copyfile(str(static / name), out / name)
    palette = styles(data.policy_names)
    pages = Pages(data, palette, out)
    pages.index()
    stems = {scenario: f"plots/{scenario_page(scenario)[:-5]}" for scenario in data.scenario_names}
    figures.scenario_plots(
        data,
        {s: (out / f"{stem}-pareto.svg", out / f"{stem}-error.svg") for s, stem in stems.items()},
        workers,
        PLOTS if pngs else (),
    )
    for scenario, stem in stems.items():
        pages.scenario(scenario, f"{stem}-pareto.svg", f"{stem}-error.svg")
    tasks = (
        [
            replay_task(data, policy, scenario, seed)
            for policy in data.policy_names
            for scenario in data.scenario_names
            for seed in data.chosen_seeds(policy, scenario).values()
            if (episode := data.episode(policy, scenario, seed)) is not None
            and episode.steps > 0  # an episode that ended before its first period shows no replay
        ]
        if replays
        else []
    )
    done = run_replays(tasks, out / "replays", workers, log)

    def replay(policy: str, scenario: str, seed: int) -> dict[str, Any] | None:
        return done.get(episode_key(policy, scenario, seed))

    for policy in data.policy_names:
        pages.policy(policy, replay, "" if replays else "Replays were not built (--no-replays).")
    return out / "index.html"
