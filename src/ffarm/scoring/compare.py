"""Two policies of a scoring run side by side, paired by seed: what ``ffarm compare`` prints.

The leaderboard divides every score by its track's reference (the DSC on the state track). To say
how a row stands against another one (a learned row against the best classical one, a residual
against its base), :func:`compare` takes the leaderboard's statistic against that row instead: per
scenario, the IQM over seeds of the policy's ``p_pos`` over the other's on the same seed, with the
leaderboard's 95% stratified-bootstrap interval and its probability of improvement (the share of
seeds won, ties counting half), computed by :func:`~ffarm.scoring.ranking.aggregate_results` with
the other row as the reference. Beside them: the ratio of median energies
(:func:`~ffarm.scoring.tracks.energy_ratio`, the budget's rule) and each one's failures. The mean
over the compared scenarios, with its interval, is the leaderboard's aggregate against that row.
A scenario's bootstrap resamples follow its place in the list compared, as on the leaderboard's
tracks, so another selection can move an interval's last digit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ffarm.files import Json
from ffarm.scoring.ranking import RANKING_METRIC, RankingSettings, aggregate_results
from ffarm.scoring.records import Estimate
from ffarm.scoring.result import ScoreResult
from ffarm.scoring.tracks import energy_ratios


@dataclass(frozen=True)
class PairedScenario:
    """One scenario of a :class:`Comparison`: ``ratio`` the IQM over the ``n_seeds`` seeds of ``p_pos``
    over the reference's, ``improvement`` the share of seeds the policy wins, ``energy_ratio`` its median
    energy over the reference's, ``failures`` the failed episodes of the policy and of the reference."""

    scenario: str
    n_seeds: int
    ratio: Estimate
    improvement: Estimate
    energy_ratio: float
    failures: tuple[int, int]


@dataclass(frozen=True)
class Comparison:
    """``policy`` against ``reference`` per scenario, and ``mean``: the mean of the ratios over them
    (the leaderboard's aggregate with ``reference`` as the reference). ``skipped``: the scenarios of the
    run left out because one of the two cannot run there."""

    policy: str
    reference: str
    scenarios: tuple[PairedScenario, ...]
    mean: Estimate
    skipped: tuple[str, ...] = ()

    def markdown(self) -> str:
        """The comparison as a Markdown table, a line for the mean and one for the skipped scenarios."""

        def estimate(e: Estimate) -> str:
            return e.text(lambda value: f"{value:.3f}")

        lines = [
            f"{self.policy} against {self.reference}, paired by seed (95% stratified-bootstrap intervals)",
            "",
            f"| scenario | seeds | {RANKING_METRIC} / {self.reference}'s (IQM) | P(better) | energy / "
            f"{self.reference}'s (medians) | failures |",
            "|---|---:|---|---|---:|---:|",
        ]
        for s in self.scenarios:
            lines.append(
                f"| {s.scenario} | {s.n_seeds} | {estimate(s.ratio)} | {estimate(s.improvement)} | "
                f"{s.energy_ratio:.3f} | {s.failures[0]} / {s.failures[1]} |"
            )
        lines += ["", f"mean over the {len(self.scenarios)} scenarios: {estimate(self.mean)}"]
        if self.skipped:
            lines.append(f"left out (one of the two cannot run there): {', '.join(self.skipped)}")
        return "\n".join(lines)

    def to_json(self) -> Json:
        return {
            "policy": self.policy,
            "reference": self.reference,
            "metric": RANKING_METRIC,
            "scenarios": [
                {
                    "scenario": s.scenario,
                    "n_seeds": s.n_seeds,
                    "ratio": s.ratio.to_json(),
                    "improvement_probability": s.improvement.to_json(),
                    "energy_ratio": s.energy_ratio,
                    "failures": list(s.failures),
                }
                for s in self.scenarios
            ],
            "mean": self.mean.to_json(),
            "skipped": list(self.skipped),
        }


def compare(result: ScoreResult, policy: str, reference: str, scenarios: Sequence[str] | None = None) -> Comparison:
    """``policy`` against ``reference`` on ``scenarios`` of ``result`` (default: every scenario of the
    run where both can run; a named scenario where one cannot is an error). :class:`ValueError` naming the
    argument when a policy or a scenario is not in the run, or the two are one policy."""
    names = result.policy_names
    for argument, name in (("policy", policy), ("reference", reference)):
        if name not in names:
            raise ValueError(f"{argument} {name!r} is not a policy of this run; it has: {', '.join(names)}")
    if policy == reference:
        raise ValueError(f"policy and reference are both {policy!r}: compare two different policies")
    stored = {(c.policy, c.scenario): c for c in result.aggregates if c.policy in (policy, reference)}
    ran = [s for s in result.scenario_names if (policy, s) in stored and (reference, s) in stored]
    runnable = [s for s in ran if stored[policy, s].runs and stored[reference, s].runs]
    if scenarios is None:
        chosen, skipped = runnable, tuple(s for s in ran if s not in runnable)
    else:
        for s in scenarios:
            if s not in runnable:
                why = "one of the two cannot run there" if s in ran else "the two did not both run it"
                raise ValueError(f"scenarios: {s!r} cannot be compared ({why}); comparable here: {', '.join(runnable)}")
        chosen, skipped = list(dict.fromkeys(scenarios)), ()
    if not chosen:
        raise ValueError(f"{policy!r} and {reference!r} share no scenario where both can run")
    both = [e for e in result.episodes if e.policy in (policy, reference) and e.scenario in chosen]
    settings = RankingSettings(reference, result.ranking.n_resamples, result.ranking.seed)
    cells, rows = aggregate_results(both, [policy, reference], chosen, settings)
    mine = {c.scenario: c for c in cells if c.policy == policy}
    theirs = {c.scenario: c for c in cells if c.policy == reference}
    energy = energy_ratios(both, policy, {s: reference for s in chosen})
    paired = []
    for s in chosen:
        ratio, improvement = mine[s].normalized_p_pos, mine[s].improvement_probability
        assert ratio is not None and improvement is not None  # both run on every chosen scenario
        paired.append(
            PairedScenario(s, mine[s].n_episodes, ratio, improvement, energy[s], (mine[s].n_failed, theirs[s].n_failed))
        )
    mean = next(r.normalized_p_pos for r in rows if r.policy == policy)
    assert mean is not None
    return Comparison(policy, reference, tuple(paired), mean, skipped)
