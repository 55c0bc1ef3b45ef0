"""A learned policy over its training seeds: pick one on validation seeds, report all on test seeds.

Training is random, so one trained model says little about a method (Henderson et al. 2018,
"Deep RL that matters"; Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice"). ``ffarm seeds SWEEP`` takes the folder of an ``ffarm train --seeds`` sweep (its
runs ``SWEEP/seed-S``, :mod:`ffarm.learning.sweep`) and

1. **selects** the seed to ship on validation seeds: every run is scored (``ffarm score``) on
   the validation seeds of the ``select`` scenarios; the lowest leaderboard score
   (``p_pos / dsc``) wins, then fewer failures, then the lower training seed. With
   ``max_energy`` only runs whose median energy is at most that factor of the DSC's on every
   selection scenario compete (if none is, the one of the lowest such factor is chosen, and the
   report says so). A mixture among them is scored member by member, as scenarios
   ``MIXTURE.MEMBER`` (:meth:`~ffarm.environments.registration.Scenario.members`): a target per test
   scenario, such as an energy bound, must hold on each member's validation episodes, which
   the mixture's pooled episodes can hide (one member above the bound, the others below);
2. **reports** every run on the test seeds of the ``scenarios`` (the suite by default): per
   scenario and training seed the leaderboard's cell (IQM over the test seeds of ``p_pos`` over
   the DSC's on the same seed), the failures and the median energy over the DSC's; then, over
   the training seeds, their IQM and its 95% percentile bootstrap interval (the training seeds
   resampled with replacement, :data:`N_RESAMPLES` times). The aggregates are the leaderboard's:
   per training seed and per track every run can run in, the mean over the track's scenarios.

The selection never sees a test seed, and the test numbers never choose anything.
``OUT/seeds.json`` and ``OUT/seeds.md`` are written atomically; the two scoring runs keep their
episode stores in ``OUT/validation`` and ``OUT/test``, so an interrupted report resumes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import cast

import numpy as np

from ffarm.environments.registration import Scenario
from ffarm.evaluation.errors import UsageError
from ffarm.evaluation.seeds import check_selectable, check_split, seed_text
from ffarm.evaluation.statistics import BOOTSTRAP_SEED, CONFIDENCE, iqm, percentile_interval, resample_indices
from ffarm.files import Json, atomic_write, json_bytes
from ffarm.policies.sources import resolve_policy
from ffarm.scoring.pipeline import score
from ffarm.scoring.ranking import DEFAULT_REFERENCE
from ffarm.scoring.report import ScoreResult, markdown_table

N_RESAMPLES = 10_000  # over a handful of training seeds the resamples are cheap
FINISHED = "finished"


@dataclass(frozen=True)
class Run:
    """One finished run of the sweep: its training seed and folder (with ``policy.toml``)."""

    seed: int
    path: Path


def find_runs(sweep: Path) -> list[Run]:
    """The finished runs ``sweep/seed-S`` (their ``metadata.json`` says so), by seed."""
    sweep = Path(sweep)
    if not sweep.is_dir():
        raise UsageError(f"SWEEP {sweep} is not a folder (give the --out folder of an `ffarm train --seeds` sweep)")
    runs: list[Run] = []
    unfinished: list[Run] = []
    for folder in sorted(sweep.glob("seed-*")):
        suffix = folder.name.removeprefix("seed-")
        if not (suffix.isdigit() and (folder / "policy.toml").is_file()):
            continue
        meta = folder / "metadata.json"
        status = json.loads(meta.read_text()).get("status") if meta.is_file() else None
        (runs if status == FINISHED else unfinished).append(Run(int(suffix), folder))
    if unfinished:
        raise UsageError(
            f"runs not finished in {sweep}: {', '.join(r.path.name for r in unfinished)} "
            "(rerun the sweep's command: it resumes them)"
        )
    if len(runs) < 2:
        raise UsageError(
            f"SWEEP {sweep} holds {len(runs)} finished run(s) seed-S with a policy.toml; "
            "a report over training seeds needs at least 2"
        )
    return sorted(runs, key=lambda r: r.seed)


def across_seeds(values: Sequence[float], n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> Json:
    """``{"iqm", "ci95", "values"}`` of one number per training seed: the IQM and its percentile
    bootstrap interval (training seeds resampled with replacement)."""
    x = np.asarray(values, dtype=float)
    samples = cast(np.ndarray, iqm(x[resample_indices(len(x), 0, n_resamples, seed)]))  # one IQM per resample
    return {"iqm": iqm(x), "ci95": list(percentile_interval(samples, CONFIDENCE)), "values": x.tolist()}


def selection_scenarios(scenarios: Sequence[Scenario]) -> list[Scenario]:
    """The scenarios the selection scores: each mixture replaced by its members, named ``MIXTURE.MEMBER``."""
    out: list[Scenario] = []
    for scenario in scenarios:
        members = scenario.members()
        out += [replace(m, name=f"{scenario.name}.{m.name}") for m in members] if members else [scenario]
    return out


@dataclass(frozen=True)
class SeedCell:
    """A training seed's run on a scenario of the test: its normalised score (``None`` where it cannot
    run), mean ``p_pos`` (m s), failures and median energy over the reference's (``None`` for a reference of 0 V² s)."""

    normalized_p_pos: float | None
    p_pos: float | None
    n_failed: int
    n_episodes: int
    energy_ratio: float | None


def _cells(result: ScoreResult, names: dict[str, int]) -> dict[int, dict[str, SeedCell]]:
    """Per training seed and scenario: its :class:`SeedCell`."""
    energy: dict[tuple[str, str], list[float]] = {}
    for record in result.episodes:
        energy.setdefault((record.policy, record.scenario), []).append(record.number("energy"))
    out: dict[int, dict[str, SeedCell]] = {}
    for cell in result.aggregates:
        if cell.policy not in names:
            continue
        reference = result.ranking.reference_for(cell.scenario)
        ref_energy = float(np.median(energy[reference, cell.scenario]))
        out.setdefault(names[cell.policy], {})[cell.scenario] = SeedCell(
            None if cell.normalized_p_pos is None else cell.normalized_p_pos.value,
            cell.mean("p_pos"),
            cell.n_failed,
            cell.n_episodes,
            float(np.median(energy[cell.policy, cell.scenario])) / ref_energy if ref_energy else None,
        )
    return out


def _ratio(cell: SeedCell) -> float:
    """The cell's energy ratio; infinite over a reference that spends nothing (:func:`ffarm.scoring.tracks.energy_ratio`)."""
    return math.inf if cell.energy_ratio is None else cell.energy_ratio


def _value(score: float | None) -> float:
    if score is None:
        raise ValueError("a run without a score (it cannot run on the scenario) has no value to select or report")
    return score


def report(
    sweep: Path,
    out: Path,
    *,
    select: Sequence[Scenario],
    scenarios: Sequence[Scenario],
    validation_seeds: list[int],
    test_seeds: list[int] | None = None,
    max_energy: float | None = None,
    workers: int | None = 1,
    progress: bool = False,
    log: Callable[[str], None] = lambda message: None,
) -> Json:
    """Select on ``validation_seeds`` of ``select``, report on ``test_seeds`` (None: the
    leaderboard's auto rule) of ``scenarios``; write ``OUT/seeds.json`` and ``OUT/seeds.md`` and
    return the content of the json (module docstring)."""
    check_split(validation_seeds, "validation", "validation seeds")
    if max_energy is not None and not (np.isfinite(max_energy) and max_energy > 0):
        raise UsageError(f"--max-energy must be a positive factor of the DSC's median energy, got {max_energy}")
    if test_seeds is not None:
        check_split(test_seeds, "test", "test seeds")
    for scenario in select:
        try:
            check_selectable(scenario, "--select")
        except ValueError as err:
            raise UsageError(str(err)) from None
    runs = find_runs(sweep)
    select = selection_scenarios(select)
    sources = [resolve_policy(str(run.path)) for run in runs]
    names = {source.name: run.seed for source, run in zip(sources, runs)}  # policy name in the scores -> training seed
    out = Path(out)

    def score_runs(scenarios: Sequence[Scenario], seeds: list[int] | None, folder: str) -> ScoreResult:
        return score(
            sources,
            scenarios,
            seeds,
            out / folder,
            workers=workers,
            progress=progress,
            plots=False,
            log=log,
            command=f"ffarm seeds ({folder})",
        )

    log(f"selecting among {len(runs)} training seeds on validation seeds of {', '.join(s.name for s in select)}")
    chosen = score_runs(select, validation_seeds, "validation")
    board = {
        row.policy: None if row.normalized_p_pos is None else row.normalized_p_pos.value for row in chosen.aggregate()
    }
    blind = [n for n in names if board[n] is None]
    if blind:  # it cannot act on a selection scenario's observation: nothing to select on
        raise UsageError(
            f"--select: run {blind[0]} cannot run on every selection scenario (it needs an observation key "
            "one lacks); select on scenarios of its track"
        )
    energy = {seed: max(_ratio(c) for c in cells.values()) for seed, cells in _cells(chosen, names).items()}
    scores = {n: _value(board[n]) for n in names}
    eligible = [n for n in names if max_energy is None or energy[names[n]] <= max_energy]
    if not eligible:
        eligible = [min(names, key=lambda n: energy[names[n]])]
        log(f"no run has a median energy within {max_energy}x the DSC's on every selection scenario: taking the lowest")
    rows = {row.policy: row for row in chosen.aggregate()}
    ranked = sorted(eligible, key=lambda n: (scores[n], rows[n].failure_rate, names[n]))
    selected = names[ranked[0]]
    log(f"selected seed {selected}; scoring every seed on the test seeds of {', '.join(s.name for s in scenarios)}")
    tested = score_runs(scenarios, test_seeds, "test")
    cells = _cells(tested, names)
    scenario_names = list(tested.scenario_names)
    tracks = {
        b.track.name: {names[r.policy]: r.score.value for r in b.rows if r.policy in names and r.score}
        for b in tested.leaderboard.boards
    }
    tracks = {name: scores for name, scores in tracks.items() if len(scores) == len(runs)}  # tracks every run runs in
    content = {
        "sweep": str(sweep),
        "training_seeds": [r.seed for r in runs],
        "selected_seed": selected,
        "selection": {
            "scenarios": [s.name for s in select],
            "seeds": chosen.seeds,
            "max_energy": max_energy,
            "energy_ratios": {str(seed): value for seed, value in energy.items()},
            "eligible": sorted(names[n] for n in eligible),
            "scores": {str(names[n]): scores[n] for n in names},
        },
        "test": {
            "seeds": tested.seeds,
            "reference": DEFAULT_REFERENCE,
            "scenario_references": dict(tested.ranking.scenario_references),
            "per_seed": {str(seed): {s: asdict(c) for s, c in cells[seed].items()} for seed in sorted(cells)},
            "scenarios": {
                s: across_seeds([_value(cells[r.seed][s].normalized_p_pos) for r in runs])
                for s in scenario_names
                if all(cells[r.seed][s].normalized_p_pos is not None for r in runs)
            },
            "tracks": {name: across_seeds([scores[r.seed] for r in runs]) for name, scores in tracks.items()},
        },
        "interval": f"{CONFIDENCE:.0%} percentile bootstrap over training seeds, {N_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}",
    }
    atomic_write(out / "seeds.json", json_bytes(content))
    atomic_write(out / "seeds.md", markdown(content).encode())
    return content


def _interval(estimate: Json) -> str:
    low, high = estimate["ci95"]
    return f"{estimate['iqm']:.3g} [{low:.3g}, {high:.3g}]"


def _reference(test: Json, scenarios: list[str]) -> str:
    """The policy (or policies) the cells of ``scenarios`` are normalised by: the DSC, or a scenario's own."""
    refs = test.get("scenario_references", {})
    return " or ".join(sorted({refs.get(s, test["reference"]) for s in scenarios}))


def markdown(content: Json) -> str:
    """The report as Markdown: the selection, then one row per training seed and the IQM row."""
    test = content["test"]
    scenarios = list(test["scenarios"])  # the scenarios every run can run on
    selection = content["selection"]
    chosen, reported = _reference(test, selection["scenarios"]), _reference(test, scenarios)
    lines = [
        f"# Training seeds of {content['sweep']}",
        "",
        f"Selected on validation seeds ({', '.join(selection['scenarios'])}; seeds {_seed_span(selection['seeds'])}): "
        f"**seed {content['selected_seed']}** (lowest p_pos / {chosen}"
        + (
            f" of the runs whose median energy is within {selection['max_energy']}x {chosen}'s on each"
            if selection["max_energy"]
            else ""
        )
        + ": "
        + ", ".join(
            f"seed {s} {v:.3f} (E {selection['energy_ratios'][s]:.2f}x)" for s, v in selection["scores"].items()
        )
        + ").",
        "",
        f"Test seeds: {_seed_span(test['seeds'])}. Cells: the leaderboard's p_pos / {reported} (IQM over the test seeds); "
        f"in brackets the failed episodes and the median energy over {reported}'s. Last row: the IQM over training seeds "
        f"[{content['interval']}].",
        "",
    ]
    tracks = test["tracks"]
    rows = []
    for i, seed in enumerate(content["training_seeds"]):
        cells = test["per_seed"][str(seed)]
        mark = " (shipped)" if seed == content["selected_seed"] else ""
        rows.append(
            [
                f"{seed}{mark}",
                *(_seed_cell(cells[s]) for s in scenarios),
                *(f"{tracks[t]['values'][i]:.3f}" for t in tracks),
            ]
        )
    rows.append(
        ["IQM [95% CI]", *(_interval(test["scenarios"][s]) for s in scenarios), *(_interval(tracks[t]) for t in tracks)]
    )
    lines.append(markdown_table(["Training seed", *scenarios, *(f"{t} track" for t in tracks)], rows))
    return "\n".join(lines) + "\n"


def _seed_cell(cell: Json) -> str:
    return f"{cell['normalized_p_pos']:.3f} ({cell['n_failed']} failed, E {cell['energy_ratio']:.2f}x)"


def _seed_span(seeds: dict[str, list[int]]) -> str:
    return "; ".join(f"{name}: {seed_text(values)}" for name, values in seeds.items())
