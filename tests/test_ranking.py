"""The leaderboard's statistics (IQM, probability of improvement, stratified bootstrap, Pareto
front) against independent references, and the ranking's properties on synthetic runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from ffarm.evaluation import statistics
from ffarm.evaluation.metrics import METRIC_KEYS, EpisodeSignals, episode_metrics
from ffarm.evaluation.statistics import (
    TIE_TOLERANCE,
    bootstrap_strata,
    iqm,
    paired_improvement,
    pareto_front,
    percentile_interval,
    pooled_iqm,
    stratum_weights,
)
from ffarm.scoring.leaderboard import rank_tracks
from ffarm.scoring.plots import pareto_points, write_pareto
from ffarm.scoring.ranking import RankingSettings, aggregate_results
from ffarm.scoring.records import EpisodeRecord, Estimate
from ffarm.scoring.report import ScoreResult, leaderboard_markdown, track_rows, unconstrained_rows
from ffarm.scoring.tracks import Track

RNG = np.random.default_rng(20211001)


def quantile_integral_iqm(x: np.ndarray, w: np.ndarray, grid: int = 400_000) -> float:
    """``2 int_{1/4}^{3/4} Q(u) du`` by the midpoint rule: the IQM's definition, computed independently."""
    order = np.argsort(x)
    cumulative = np.cumsum(w[order]) / np.sum(w)
    u = 0.25 + (np.arange(grid) + 0.5) * 0.5 / grid
    return float(np.mean(x[order][np.minimum(np.searchsorted(cumulative, u), len(x) - 1)]))


# ----------------------------------------------------------------------------------------------
# Interquartile mean
@pytest.mark.parametrize("n", [4, 8, 20, 100])
def test_iqm_with_equal_weights_is_scipy_trim_mean_when_n_is_divisible_by_4(n):
    x = RNG.lognormal(size=(3, n))
    np.testing.assert_allclose(iqm(x), stats.trim_mean(x, 0.25, axis=-1), rtol=1e-12)


def test_pooled_iqm_is_rliables_iqm_when_every_task_has_the_same_runs():
    scores = RNG.normal(size=(12, 5))  # rliable: (runs, tasks), IQM = trim_mean over all of them
    rliable = stats.trim_mean(scores, proportiontocut=0.25, axis=None)
    assert pooled_iqm([scores[:, t] for t in range(5)]) == pytest.approx(rliable, rel=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 6, 50])
def test_weighted_iqm_is_the_mean_of_the_middle_half_of_the_distribution(n):
    x = RNG.normal(size=n)
    w = RNG.uniform(0.1, 2.0, size=n)
    assert iqm(x, w) == pytest.approx(quantile_integral_iqm(x, w), abs=1e-4)
    assert iqm(x) == pytest.approx(quantile_integral_iqm(x, np.ones(n)), abs=1e-4)


def test_weighted_iqm_properties():
    assert iqm([1.0, 2.0, 3.0, 4.0, 5.0, 100.0]) == pytest.approx(3.5, rel=1e-12)  # 1/12 of 2 and 5, 1/6 of 3 and 4
    assert iqm(np.full(7, 0.3)) == 0.3  # a constant, exactly
    x = RNG.normal(size=9)
    assert iqm(x) == pytest.approx(iqm(RNG.permutation(x)), rel=1e-12)
    counts = np.array([3, 1, 2, 1, 4, 1, 1, 2, 1])  # integer weights = repeating the values
    assert iqm(x, counts) == pytest.approx(iqm(np.repeat(x, counts)), rel=1e-12)
    assert iqm(x, 5 * counts) == pytest.approx(iqm(x, counts), rel=1e-12)  # only relative weights count
    worse = x.copy()
    worse[np.argmax(x)] += 10.0  # the largest value is cut: making it larger changes nothing
    assert iqm(worse) == pytest.approx(iqm(x), rel=1e-12)
    # Each stratum weighs the same, shared by its values.
    np.testing.assert_allclose(stratum_weights([1, 4]), [0.5, 0.125, 0.125, 0.125, 0.125])
    for bad, message in [
        (([1.0, np.nan],), "finite"),
        (([],), "non-empty"),
        (([1.0, 2.0], [1.0, -1.0]), "non-negative"),
        (([1.0, 2.0], [0.0, 0.0]), "not all zero"),
        (([1.0, 2.0], [1.0]), "2 finite"),
    ]:
        with pytest.raises(ValueError, match=message):
            iqm(*bad)


# ----------------------------------------------------------------------------------------------
# Probability of improvement
def test_paired_improvement_counts_the_seeds_a_policy_wins_and_ties_within_the_tolerance():
    y = RNG.uniform(1.0, 2.0, size=12)
    x = y * RNG.choice([0.5, 2.0], size=12)  # a clear win or loss on each seed
    wins = np.mean(x < y)
    assert paired_improvement(x, y) == pytest.approx(wins, rel=1e-12)
    assert paired_improvement(y, y) == 0.5  # against itself: every seed a tie
    # Within a relative 1e-3 of the reference's score a seed is a tie, counted one half, whichever side it is on.
    assert paired_improvement(y * (1 - 0.9 * TIE_TOLERANCE), y) == 0.5
    assert paired_improvement(y * (1 + 0.9 * TIE_TOLERANCE), y) == 0.5
    assert paired_improvement(y * (1 - 1.1 * TIE_TOLERANCE), y) == 1.0
    assert paired_improvement(y * (1 + 1.1 * TIE_TOLERANCE), y) == 0.0
    np.testing.assert_allclose(paired_improvement(np.stack([x, y]), np.stack([y, y])), [wins, 0.5])
    for bad in ((x, y[:5]), (x, -y)):
        with pytest.raises(ValueError, match="paired"):
            paired_improvement(*bad)


# ----------------------------------------------------------------------------------------------
# Stratified bootstrap
def test_bootstrap_interval_of_a_mean_matches_the_normal_interval():
    x = RNG.normal(3.0, 2.0, size=200)
    point, resampled = bootstrap_strata([x[None]], lambda d: np.mean(d[..., 0, :], axis=-1))
    low, high = percentile_interval(resampled[0])
    half = stats.norm.ppf(0.975) * np.std(x) / np.sqrt(x.size)  # the bootstrap's variance uses ddof = 0
    assert point[0] == pytest.approx(np.mean(x), rel=1e-12)
    assert (high - low) / 2 == pytest.approx(half, rel=0.08)  # 2,000 resamples: a few % of Monte Carlo error
    assert (low + high) / 2 == pytest.approx(np.mean(x), abs=0.1 * half)


def test_bootstrap_interval_of_the_iqm_covers_the_true_centre_at_about_the_nominal_rate():
    draws, covered = 200, 0
    for _ in range(draws):  # normal samples: the IQM of the distribution is its mean
        x = RNG.normal(1.0, 0.5, size=40)
        _, resampled = bootstrap_strata([x[None]], lambda d: iqm(d[..., 0, :]), n_resamples=1000)
        low, high = percentile_interval(resampled[0])
        covered += low <= 1.0 <= high
    assert 0.88 <= covered / draws <= 0.99  # binomial sd 1.5% about 0.95; percentile intervals run a little short


def test_stratified_bootstrap_agrees_with_scipy_and_leaves_a_single_seed_fixed():
    a, b = RNG.normal(0.0, 1.0, size=30), RNG.normal(5.0, 3.0, size=12)
    mean = lambda d: np.mean(d[..., 0, :], axis=-1)  # noqa: E731
    _, resampled = bootstrap_strata([a[None], b[None]], mean, n_resamples=4000)
    ours = percentile_interval(np.mean(resampled, axis=0))
    # scipy resamples each sample independently: the same stratified scheme (with its own draws).
    ref = stats.bootstrap(
        (a, b),
        lambda s, t, axis=-1: (np.mean(s, axis) + np.mean(t, axis)) / 2,
        method="percentile",
        n_resamples=4000,
        rng=np.random.default_rng(1),
    ).confidence_interval
    width = ref.high - ref.low
    assert ours == pytest.approx((ref.low, ref.high), abs=0.05 * width)
    # A deterministic scenario (one seed) is always itself: no variance, and the others' draws do not change.
    _, with_single = bootstrap_strata([a[None], np.array([[7.0]])], mean, n_resamples=4000)
    np.testing.assert_array_equal(with_single[1], 7.0)
    np.testing.assert_array_equal(with_single[0], resampled[0])
    # Reproducible: the draws depend on the seed only.
    np.testing.assert_array_equal(
        bootstrap_strata([a[None]], mean, 500, seed=3)[1], bootstrap_strata([a[None]], mean, 500, seed=3)[1]
    )
    assert not np.array_equal(
        bootstrap_strata([a[None]], mean, 500, seed=3)[1], bootstrap_strata([a[None]], mean, 500, seed=4)[1]
    )


# ----------------------------------------------------------------------------------------------
# Ranking
def record(policy, scenario, seed, p_pos=None, failed=False, energy=1.0, metrics=None) -> EpisodeRecord:
    return EpisodeRecord(
        policy=policy,
        scenario=scenario,
        seed=seed,
        metrics={"p_pos": p_pos, "failed": failed, "energy": energy} if metrics is None else metrics,
        steps=1,
        duration=0.01,
        termination_reason=None,
    )


def run(
    table: dict[str, dict[str, list[float]]], reference: dict[str, list[float]] | None = None
) -> list[EpisodeRecord]:
    """Records from ``{policy: {scenario: [p_pos per seed]}}``; ``reference``: dsc's (default 1.0 per seed)."""
    scenarios = next(iter(table.values()))
    ref = reference or {s: [1.0] * len(v) for s, v in scenarios.items()}
    return [
        record(p, s, k, v)
        for p, cells in {"dsc": ref, **table}.items()
        for s, vs in cells.items()
        for k, v in enumerate(vs)
    ]


def test_the_reference_scores_one_and_is_not_compared_with_itself():
    ref = {"s": list(RNG.uniform(1, 2, size=10)), "d": [1.7]}
    records = run({"a": {"s": [2 * v for v in ref["s"]], "d": [3.4]}}, reference=ref)
    aggregates, board = aggregate_results(records, ["dsc", "a"], ["s", "d"])
    dsc = next(row for row in board if row.policy == "dsc")
    assert dsc.normalized_p_pos == Estimate(1.0, (1.0, 1.0))
    assert dsc.improvement_probability is None  # no comparison with itself, in the row and in its cells
    assert all(c.improvement_probability is None for c in aggregates if c.policy == "dsc")
    a = next(row for row in board if row.policy == "a")
    assert a.normalized_p_pos.value == pytest.approx(2.0, rel=1e-12)  # paired: twice dsc's on every seed
    assert a.improvement_probability.value < 0.5
    cell = next(c for c in aggregates if c.policy == "a" and c.scenario == "d")
    assert cell.normalized_p_pos == Estimate(2.0, None)  # one seed: no interval


def test_a_small_difference_on_a_deterministic_scenario_cannot_outweigh_a_clear_one_on_the_stochastic_one():
    seeds = 20
    a_stochastic = list(np.linspace(0.45, 0.55, seeds))  # a is about 37% better than b on the stochastic scenario...
    b_stochastic = list(np.linspace(0.75, 0.85, seeds))
    a = {"d1": [1.0], "d2": [1.0016], "d3": [1.1], "d4": [1.2], "s": a_stochastic}  # ...and 0.16% worse on d2
    b = {"d1": [1.0], "d2": [1.0], "d3": [1.1], "d4": [1.2], "s": b_stochastic}
    _, board = aggregate_results(run({"a": a, "b": b}), ["dsc", "a", "b"], list(a))
    rank = {row.policy: row.rank for row in board}
    assert rank["a"] < rank["b"]
    # The pooled IQM ("a scenario uniformly, then a seed") cuts the stochastic scenario of both and so ranks b first:
    # why the ranking takes the IQM within each scenario instead (ffarm.scoring.ranking).
    assert pooled_iqm(list(b.values())) < pooled_iqm(list(a.values()))


def test_episodes_that_all_fail_early_rank_below_the_zero_policy():
    dt, horizon = 0.01, 3000  # 30 s

    def metrics_of(error: float, steps: int, volts: float, failed: bool) -> dict:
        signals = EpisodeSignals(
            dt,
            np.full(steps + 1, error),
            np.zeros(steps + 1),
            np.full((steps, 2), volts),
            np.zeros((steps, 2), bool),
            np.zeros(steps),
            failed=failed,
            horizon_steps=horizon,
            error_bound=3.0,
            voltage_bound=250.0,
        )
        return episode_metrics(signals)

    rows = {"dsc": (0.05, horizon, 20.0, False), "zero": (1.0, horizon, 0.0, False), "crash": (0.2, 50, 100.0, True)}
    records = [
        record(p, s, k, metrics=metrics_of(e * (1 + 0.01 * k), n, v, f))
        for p, (e, n, v, f) in rows.items()
        for s, seeds in (("paper", 1), ("uncertain", 6))
        for k in range(seeds)
    ]
    unpenalized = metrics_of(0.2, 50, 100.0, False)["p_pos"]
    assert unpenalized < metrics_of(1.0, horizon, 0.0, False)["p_pos"]  # the part run is shorter...
    aggregates, board = aggregate_results(records, list(rows), ["paper", "uncertain"])
    # ...but it ranks last
    assert [(row.policy, row.rank) for row in board] == [("dsc", 1), ("zero", 2), ("crash", 3)]
    assert board[2].failure_rate == 1.0 and board[2].n_failed == 7
    assert all(a.rank == 3 for a in aggregates if a.policy == "crash")


def test_policies_failing_the_same_episodes_are_ordered_by_when_they_fail():
    def failure(policy, scenario, seed, time):
        return record(policy, scenario, seed, metrics={"p_pos": 90.0, "failed": True, "failure_time": time})

    records = [record("dsc", s, k, 1.0) for s, n in (("d", 1), ("s", 4)) for k in range(n)]
    records += [failure("early", s, k, 0.3) for s, n in (("d", 1), ("s", 4)) for k in range(n)]
    records += [failure("late", s, k, 17.0 + k) for s, n in (("d", 1), ("s", 4)) for k in range(n)]
    aggregates, board = aggregate_results(records, ["dsc", "early", "late"], ["d", "s"])
    assert board[1].normalized_p_pos == board[2].normalized_p_pos  # every failure scores the bound...
    # ...later is better
    assert [(row.policy, row.rank) for row in board] == [("dsc", 1), ("late", 2), ("early", 3)]
    assert board[1].mean_failure_time == pytest.approx((17.0 + 18.5) / 2)
    assert board[2].mean_failure_time == pytest.approx(0.3)
    assert {(a.policy, a.scenario): a.rank for a in aggregates if a.policy != "dsc"} == {
        ("late", "d"): 2,
        ("late", "s"): 2,
        ("early", "d"): 3,
        ("early", "s"): 3,
    }


def test_per_scenario_ranks_put_failures_first_and_equal_scores_share_a_rank():
    records = run({"a": {"s": [1.0, 1.0]}, "b": {"s": [0.5, 0.5]}, "c": {"s": [1.0, 1.0]}})
    records.append(record("f", "s", 0, 0.1, failed=True))
    records.append(record("f", "s", 1, 0.1))
    aggregates, board = aggregate_results(records, ["dsc", "a", "b", "c", "f"], ["s"])
    # f failed once: last in the scenario despite the smallest p_pos (these synthetic p_pos carry no failure charge).
    assert {a.policy: a.rank for a in aggregates} == {"b": 1, "dsc": 2, "a": 2, "c": 2, "f": 5}
    assert [(row.policy, row.rank) for row in board if row.policy != "f"] == [("b", 2), ("dsc", 3), ("a", 3), ("c", 3)]


def test_ranking_needs_the_reference_on_the_same_seeds():
    with pytest.raises(ValueError, match="reference policy 'dsc' has no episode on scenario 's'"):
        aggregate_results([record("a", "s", 0, 1.0)], ["a"], ["s"])
    with pytest.raises(ValueError, match=r"ran seeds \[0, 1\] on scenario 's', the reference 'dsc' ran \[0\]"):
        aggregate_results(
            [record("dsc", "s", 0, 1.0), record("a", "s", 0, 1.0), record("a", "s", 1, 1.0)], ["dsc", "a"], ["s"]
        )
    _, board = aggregate_results(
        [record("ref", "s", 0, 2.0), record("a", "s", 0, 1.0)], ["ref", "a"], ["s"], RankingSettings(reference="ref")
    )
    assert [(row.policy, row.normalized_p_pos.value) for row in board] == [("a", 0.5), ("ref", 1.0)]


# ----------------------------------------------------------------------------------------------
# Pareto front, tables
def test_pareto_front_keeps_exactly_the_non_dominated_points():
    points = np.array([[0.0, 30.0], [1.0, 2.0], [2.0, 1.0], [2.0, 3.0], [3.0, 1.0], [1.0, 2.0], [5.0, 0.5], [4.0, 4.0]])
    # (2, 3) is beaten by (1, 2); (3, 1) by (2, 1) with the same p_pos; (4, 4) by several; the two (1, 2) tie.
    np.testing.assert_array_equal(pareto_front(points), [True, True, True, False, False, True, True, False])
    assert pareto_front([[1.0, 1.0]]).tolist() == [True]
    for p in RNG.uniform(size=(20, 6, 2)):  # against the definition, pair by pair
        brute = [not any(np.all(q <= x) and np.any(q < x) for q in p) for x in p]
        np.testing.assert_array_equal(pareto_front(p), brute)
    with pytest.raises(ValueError, match="shape"):
        pareto_front([1.0, 2.0])


def synthetic_result() -> ScoreResult:
    records = run({"cheap": {"s": [3.0, 3.2, 2.9], "d": [2.0]}, "costly": {"s": [0.5, 0.6, 0.55], "d": [0.4]}})
    for r in records:
        r.metrics["energy"] = {"dsc": 10.0, "cheap": 0.0, "costly": 100.0}[r.policy] + r.seed
    records[-1].metrics["failed"] = True  # costly fails on d
    for r in records:  # every metric a record has (results.json, read back, needs them); unknown here
        r.metrics.update({key: r.metrics.get(key) for key in METRIC_KEYS})
    policies, scenarios = ["dsc", "cheap", "costly"], ["s", "d"]
    aggregates, _ = aggregate_results(records, policies, scenarios)
    board = rank_tracks(records, policies, [Track("state", ("s", "d"), (), "dsc")], RankingSettings())
    return ScoreResult(
        "test",
        "ffarm score",
        [{"name": p} for p in policies],
        {s: {"description": f"scenario {s}"} for s in scenarios},
        {"s": [0, 1, 2], "d": [0]},
        records,
        aggregates,
        board,
    )


def test_pareto_points_and_plot_of_a_result(tmp_path):
    result = synthetic_result()
    names, points, failed = pareto_points(result, "d")
    assert names == ["dsc", "cheap", "costly"] and failed.tolist() == [False, False, True]
    np.testing.assert_allclose(points, [[10.0, 1.0], [0.0, 2.0], [100.0, 0.4]])
    assert pareto_front(points).tolist() == [True, True, True]  # each buys its p_pos with energy
    pytest.importorskip("matplotlib")
    assert write_pareto(result, tmp_path / "pareto.png").read_bytes()[:4] == b"\x89PNG"


def test_tables_show_the_score_its_interval_the_budget_and_the_failures():
    result = synthetic_result()
    board = result.leaderboard.board("state")
    header, rows = track_rows(result, board)
    assert header == [
        "Rank",
        "Policy",
        "s",
        "d (1 episode)",
        "Energy / dsc (max)",
        "Failure rate",
        "p_pos / dsc [95% CI]",
        "P(better than dsc) [95% CI]",
    ]
    # costly tracks best but spends 10x dsc's energy: over the 2x budget, listed below every ranked policy.
    assert [r[:2] for r in rows] == [["1", "dsc"], ["2", "cheap"], ["over budget", "costly"]]
    assert rows[2][3] == "0.400 (1/1 failed)" and rows[2][4] == "10x (d)" and rows[2][5] == "50%"
    assert rows[0][6:] == ["1.00 [1.00, 1.00]", "-"]  # the reference: no comparison with itself
    assert board.best.policy == "dsc" and board.row("costly").energy_ratio == {"s": 101.0 / 11.0, "d": 10.0}
    _, free = unconstrained_rows(board)  # by score alone
    assert [r[:2] for r in free] == [["1", "costly"], ["2", "dsc"], ["3", "cheap"]] and free[0][-1] == "no"
    text = leaderboard_markdown(result)
    assert (
        "## Track state" in text
        and "| Rank | Policy | s | d (1 episode) |" in text
        and "## d" in text
        and "pareto.png" in text
    )
    data = json.loads(json.dumps(result.to_json()))
    assert data["ranking"]["reference"] == "dsc" and data["ranking"]["n_resamples"] == statistics.N_RESAMPLES
    assert [row["policy"] for row in data["tracks"]["state"]["ranking"]] == ["dsc", "cheap", "costly"]
