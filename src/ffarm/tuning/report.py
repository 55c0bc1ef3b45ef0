"""The folder a study leaves: ``policy.toml``, ``tune.json``, ``README.md``, ``history.png``, ``importances.png``.

* ``policy.toml``: the best trial as a policy ``ffarm score --policies DIR`` runs (batched, like a
  shipped baseline): for a controller, ``loader = "ffarm.control:configured_policy"``,
  ``[options]`` holding the ``controller`` and every parameter (:func:`ffarm.control.configured_policy`),
  so it does not change when the config it was tuned from does; for an RL study, the best
  trial's own ``policy.toml`` and ``model.zip`` (:mod:`ffarm.tuning.rl`).
* ``tune.json``: the command, baseline, scenarios (environment arguments), training and
  validation seeds, sampler, search space, objective, budget (trials x environment steps, the
  simulated seconds of the objective's episodes, wall time), the best trial (parameters, training and validation scores) and the
  untuned config's scores on the same seeds, each scenario's reference and its ``p_pos`` per split,
  ``confirmed`` (the best trial is no worse than the untuned config on the validation seeds,
  without failures) and ``parameters`` (all of them, as in ``policy.toml``).
* ``history.png`` and ``importances.png``: Optuna's matplotlib plots of the optimisation
  history and of the parameter importances. The importances use PED-ANOVA
  (``optuna.importance.PedAnovaImportanceEvaluator``): Optuna's default, fANOVA, needs
  scikit-learn, which ffarm does not install. A study too small for it gets no importance plot
  (the README says why).

Every file is written atomically (:func:`ffarm.files.atomic_write`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna

from ffarm.evaluation.seeds import seed_text
from ffarm.files import Json, atomic_write, json_bytes, toml_value

LOADER = "ffarm.control:configured_policy"
SUMMARY_FILE, README_FILE, HISTORY_PLOT, IMPORTANCE_PLOT = "tune.json", "README.md", "history.png", "importances.png"


def policy_toml(summary: Json) -> str:
    """The ``policy.toml`` of the best trial (module docstring)."""
    baseline = summary["baseline"]
    description = (
        f"{baseline['name']} tuned by ffarm tune (trial {summary['best']['trial']} of {summary['budget']['trials']}) "
        f"on training seeds {seed_text(summary['seeds'])} of {', '.join(summary['scenarios'])}; see tune.json"
    )
    lines = [
        f"description = {toml_value(description)}",
        f"loader = {toml_value(LOADER)}",
        "",
        "[options]",
        f"controller = {toml_value(baseline['controller'])}",
    ]
    lines += [f"{name} = {toml_value(value)}" for name, value in summary["parameters"].items()]
    return "\n".join(lines) + "\n"


def value_text(value: Any) -> str:
    """A parameter value for the README and the terminal: numbers to 4 significant digits."""
    return f"{value:.4g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def single_reference(references: dict[str, str]) -> str | None:
    """The one reference policy of every scenario, or None when the scenarios' references differ."""
    names = set(references.values())
    return names.pop() if len(names) == 1 else None


def reference_text(references: dict[str, str]) -> str:
    """Whose ``p_pos`` divides the score: ``the `dsc` reference's``, or per scenario when they differ."""
    if (name := single_reference(references)) is not None:
        return f"the `{name}` reference's"
    return (
        "the scenario's reference's ("
        + ", ".join(f"`{ref}` on {scenario}" for scenario, ref in references.items())
        + ")"
    )


def _energy(result: Json) -> str:
    return f"{max(result['energy_ratio'].values()):.3g}x" if result.get("energy_ratio") else "-"


def studies_table(summaries: dict[str, Json], folders: str = "baselines") -> str:
    """docs/tuning.md's table of shipped tuned folders (name -> its ``tune.json``): what each study searched,
    on what, with which budget, and what it found (``tests/test_readme.py`` keeps it the shipped files');
    ``folders``: the link to the folders' parent, from the page."""
    lines = [
        "| Folder | Scenarios | Budget | Wall time | Score, training / validation (untuned) | "
        "Energy / reference, validation (untuned) |",
        "|---|---|---|---|---|---|",
    ]
    for name, summary in summaries.items():
        budget, best, untuned = summary["budget"], summary["best"], summary["untuned"]
        lines.append(
            f"| [`{name}`]({folders}/{name}/README.md) | {', '.join(summary['scenarios'])} | {budget['trials']} trials x "
            f"{budget['episodes_per_trial']} episodes, {budget['env_steps']:,} env steps | {budget['wall_seconds']:.0f} s | "
            f"{_score(best['training'])} / {_score(best['validation'])} ({_score(untuned['training'])} / "
            f"{_score(untuned['validation'])}) | {_energy(best['validation'])} ({_energy(untuned['validation'])}) |"
        )
    return "\n".join(lines)


def _score(result: Json) -> str:
    return f"{result['score']:.4g}" + (f" ({result['n_failed']} failed)" if result.get("n_failed") else "")


def readme(summary: Json, notes: list[str]) -> str:
    """A short generated README of the folder."""
    best, untuned, budget, baseline = summary["best"], summary["untuned"], summary["budget"], summary["baseline"]
    trials = ", `trials/<number>/` (each trial's training run)" if "model.zip" in summary["policy_files"] else ""
    rows = [
        f"| `{name}` | {value_text(untuned['parameters'][name])} | {value_text(value)} |"
        for name, value in best["parameters"].items()
    ]
    text = [
        f"# {baseline['name']}, tuned",
        "",
        f"Made by `{summary['command']}` (ffarm {summary['ffarm_version']}): {budget['trials']} trials of "
        f"{summary['sampler']['kind']} (seed {summary['sampler']['seed']}) over {baseline['search_table']}, "
        f"each trial {baseline['trial']} on training seeds {seed_text(summary['seeds'])} of "
        f"{', '.join(summary['scenarios'])}. Budget: {budget['trials']} trials, {budget['env_steps']:,} environment "
        f"steps (control periods) in all, {budget['wall_seconds']:.0f} s of wall time running trials.",
        "",
        f"Objective: the leaderboard's score, `p_pos` / {reference_text(summary['objective']['references'])} on the "
        "same seed, IQM over the seeds, "
        "mean over the scenarios (lower is better), among the feasible trials: no failed episode, and on every scenario "
        f"a median energy at most {summary['objective']['energy_budget']:g}x the reference's on the same seeds (the "
        "leaderboard's actuation budget). Trial 0 is the untuned config, so the result is never worse than it on the "
        "training seeds (unless the untuned config is infeasible).",
        "",
        *([baseline["note"], ""] if baseline.get("note") else []),
        "| | untuned | tuned |",
        "|---|---|---|",
        *rows,
        f"| score, training seeds | {_score(untuned['training'])} | {_score(best['training'])} |",
        f"| score, validation seeds {seed_text(summary['validation_seeds'])} | {_score(untuned['validation'])} | "
        f"{_score(best['validation'])} |",
        f"| energy / reference (largest over scenarios), validation seeds | {_energy(untuned['validation'])} | "
        f"{_energy(best['validation'])} |",
        "",
        "Confirmed on the validation seeds."
        if summary["confirmed"]
        else "**Not confirmed**: on the validation seeds the tuned parameters do no better than the untuned config (or fail, "
        "or exceed the energy budget).",
        "",
        "Score it on test seeds with `ffarm score --policies <this folder>`. Files: "
        f"{' and '.join(f'`{name}`' for name in summary['policy_files'])} (the tuned policy), `tune.json` (everything "
        "above), `history.png`, `importances.png`; the command's `--out` folder also keeps `study.db` (the Optuna study: "
        "rerun the command to resume or extend it), `reference.json` (the references' episodes)"
        f"{trials}.",
    ]
    return "\n".join(text + ([""] + notes if notes else [])) + "\n"


def _plot(path: Path, draw: Callable[[], Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # optuna.visualization.matplotlib
        ax = draw()
    fig = ax.figure
    fig.set_size_inches(7.5, 4.5)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)


def write_plots(out: Path, study: optuna.Study, notes: list[str], references: dict[str, str]) -> list[Path]:
    """``history.png`` and, when the study allows it, ``importances.png`` (module docstring); ``notes`` gets why not.
    ``references``: each scenario's reference policy, for the score's axis label."""
    from optuna.visualization import matplotlib as vis

    label = f"score: p_pos / {single_reference(references) or 'the reference'}'s, IQM over seeds"
    written = [out / HISTORY_PLOT]

    def history() -> Any:
        ax = vis.plot_optimization_history(study)
        ax.set_yscale("log")  # a trial with failures scores tens of times the others
        ax.set_ylabel(label)
        return ax

    _plot(written[0], history)
    try:
        evaluator = optuna.importance.PedAnovaImportanceEvaluator()
        _plot(out / IMPORTANCE_PLOT, lambda: vis.plot_param_importances(study, evaluator=evaluator))
        written.append(out / IMPORTANCE_PLOT)
    except (ValueError, RuntimeError, ZeroDivisionError) as err:
        (out / IMPORTANCE_PLOT).unlink(missing_ok=True)
        notes.append(f"No `{IMPORTANCE_PLOT}`: PED-ANOVA could not rank the parameters of this study ({err}).")
    return written


def write_outputs(
    out: Path,
    summary: Json,
    study: optuna.Study,
    policy: dict[str, str | bytes],
    plots: bool,
    log: Callable[[str], None] = lambda message: None,
) -> list[Path]:
    """Write the folder's files (module docstring), ``policy`` (name -> content) first; the paths written."""
    summary["policy_files"] = list(policy)
    for name, content in policy.items():
        atomic_write(out / name, content)
    atomic_write(out / SUMMARY_FILE, json_bytes(summary))
    notes: list[str] = []
    written = [*(out / name for name in policy), out / SUMMARY_FILE]
    if plots:
        written += write_plots(out, study, notes, summary["objective"]["references"])
    for note in notes:
        log(note)
    atomic_write(out / README_FILE, readme(summary, notes))
    return [*written, out / README_FILE]
