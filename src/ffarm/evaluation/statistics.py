"""The leaderboard's statistics: interquartile mean, probability of improvement, stratified bootstrap, Pareto front.

Pure numpy functions of score arrays (no episode, no file); :mod:`ffarm.scoring.ranking`
applies them to the normalised scores. They follow Agarwal et al. (2021), "Deep RL at the edge
of the statistical precipice" (the ``rliable`` library), with lower scores better (errors).

## Interquartile mean (:func:`iqm`)

The IQM of a discrete distribution with values ``x_i`` and probabilities ``w_i`` (weights
normalised to sum to 1) is the mean of its middle half: ``2 int_{1/4}^{3/4} Q(u) du``, ``Q``
its quantile function. Sorted, value ``x_(i)`` covers ``[c_(i-1), c_(i))`` of ``u``, ``c`` the
cumulative weights, and enters with the weight of that interval inside ``[1/4, 3/4]``: 25% of
the *weight* is cut at each end, a value straddling a cut enters with the part inside. With
equal weights and ``n`` divisible by 4 this is ``scipy.stats.trim_mean(x, 0.25)``, rliable's
IQM; for other ``n`` it cuts exactly ``n / 4`` values at each end (rliable, through
``trim_mean``, cuts ``floor(n / 4)``).

## Probability of improvement (:func:`paired_improvement`)

The scores of the leaderboard are paired: a policy and its reference run the same scenario and
seed, hence the same drawn plant and start. The probability of improvement is therefore the
paired one: the share of seeds on which the policy's score ``x`` beats the reference's ``y`` on
the same seed, a *tie* counting one half. A tie is a relative difference within
:data:`TIE_TOLERANCE` = 1e-3 (``|x / y - 1| <= 1e-3``): far above the integrator's error
(docs/protocol.md, section 7) and below any difference a reader would call better, so that two
controllers that differ by rounding (the DSC with and without a velocity observer on a
full-state scenario, 1e-4 apart) are not counted as one beating the other 50 times out of 50.
1 if the policy wins on every seed, 0 if it never does, 1/2 against itself (every seed a tie).
(Earlier releases compared all ``n m`` pairs of episodes, rliable's definition for unpaired
runs, which mixes the difficulty of different seeds into the comparison and counted 1e-5
differences as wins.)

## Stratified bootstrap (:func:`bootstrap_strata`, :func:`percentile_interval`)

A stratum is a scenario; its columns are its seeds. Each resample draws, independently in each
stratum, as many columns as it has, with replacement; a stratum of one column (a deterministic
scenario) is always itself and adds no variance. The columns are resampled whole, so paired
rows (a policy's and the reference's score on the same seed) stay paired. The interval is the
percentile interval: the 2.5% and 97.5% quantiles (linear interpolation) of the statistic over
the resamples. The draws depend only on ``(seed, stratum index, stratum size)``: every policy
of a run is resampled with the same seeds (common random numbers), and results are
reproducible. ``scipy.stats.bootstrap`` resamples several samples the same stratified way
(``paired=False``) but is not used: it refuses a sample of fewer than two observations, and
each deterministic scenario has one; here, too, the per-scenario intervals of the tables and
the overall one come from the same resamples. (``tests/test_ranking.py`` checks the two agree.)

## Pareto front (:func:`pareto_front`)

The points no other point dominates, for two criteria both minimised: ``p`` dominates ``q`` when
``p <= q`` in both and ``p < q`` in one. Equal points do not dominate each other.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

CONFIDENCE = 0.95
TIE_TOLERANCE = 1e-3  # relative difference within which two paired scores tie (module docstring)
N_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
TRIM = 0.25  # weight cut at each end by the interquartile mean


def _finite(values: np.ndarray | Sequence[float], name: str) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"{name} must be a non-empty array of finite numbers, got {values!r}")
    return values


def iqm(
    values: np.ndarray | Sequence[float], weights: np.ndarray | Sequence[float] | None = None
) -> np.ndarray | float:
    """Interquartile mean along the last axis of ``values`` (module docstring), with optional
    ``weights`` (one per value along that axis, non-negative, not all zero; default equal).
    A float for 1-d ``values``, else an array of the leading shape."""
    x = _finite(values, "values")
    n = x.shape[-1]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError(f"weights must be {n} finite non-negative numbers, not all zero, got {weights!r}")
    order = np.argsort(x, axis=-1, kind="stable")
    ws = w[order] / w.sum()
    upper = np.cumsum(ws, axis=-1)
    inside = np.clip(np.minimum(upper, 1 - TRIM) - np.maximum(upper - ws, TRIM), 0.0, None)
    # Dividing by the weight kept (1/2 up to rounding) makes the IQM of a constant that constant exactly.
    out = np.sum(inside * np.take_along_axis(x, order, axis=-1), axis=-1) / np.sum(inside, axis=-1)
    return float(out) if out.ndim == 0 else out


def stratum_weights(sizes: Sequence[int]) -> np.ndarray:
    """Weights giving each stratum (scenario) the same total, shared equally by its values:
    ``1 / (S n_s)`` for the ``n_s`` values of stratum ``s`` of ``S`` (concatenated in order)."""
    if not sizes or any(n < 1 for n in sizes):
        raise ValueError(f"sizes must be positive counts, got {list(sizes)!r}")
    return np.concatenate([np.full(n, 1.0 / (len(sizes) * n)) for n in sizes])


def pooled_iqm(strata: Sequence[np.ndarray]) -> float:
    """The IQM of "pick a stratum uniformly, then one of its values uniformly": :func:`iqm` of all
    values with :func:`stratum_weights`. Not the leaderboard's aggregate (see
    :mod:`ffarm.scoring.ranking` for why); kept to show the difference in the tests."""
    pooled = iqm(
        np.concatenate([np.asarray(s, dtype=float) for s in strata]), stratum_weights([len(s) for s in strata])
    )
    assert isinstance(pooled, float)  # iqm of 1-d values
    return pooled


def paired_improvement(
    x: np.ndarray | Sequence[float], y: np.ndarray | Sequence[float], tie: float = TIE_TOLERANCE
) -> np.ndarray | float:
    """The share of paired scores (last axis; ``x`` and ``y`` of one shape, ``y > 0``) on which ``x``
    is lower than ``y`` by more than ``tie`` relative to ``y``, a tie (``|x / y - 1| <= tie``) counting
    one half (module docstring)."""
    x, y = _finite(x, "x"), _finite(y, "y")
    if x.shape != y.shape or np.any(y <= 0):
        raise ValueError(f"x and y must be paired scores of one shape with y > 0, got shapes {x.shape} and {y.shape}")
    change = x / y - 1.0
    out = np.mean(np.where(np.abs(change) <= tie, 0.5, (change < 0).astype(float)), axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def resample_indices(n: int, stratum: int, n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """``(n_resamples, n)`` column indices drawn with replacement for stratum number ``stratum``;
    a function of ``(seed, stratum, n)`` only (module docstring)."""
    if n < 1 or n_resamples < 1:
        raise ValueError(f"n and n_resamples must be at least 1, got {n} and {n_resamples}")
    if n == 1:
        return np.zeros((n_resamples, 1), dtype=np.intp)
    return np.random.default_rng([seed, stratum, n]).integers(0, n, size=(n_resamples, n))


def bootstrap_strata(
    strata: Sequence[np.ndarray],
    statistic: Callable[[np.ndarray], np.ndarray],
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    ids: Sequence[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per stratum, ``statistic`` on the data and on its stratified-bootstrap resamples.

    ``strata[s]`` has shape ``(k, n_s)``: ``k`` paired rows (e.g. a policy's and the reference's
    scores) over the ``n_s`` seeds of stratum ``s``; ``statistic`` maps an array ``(..., k, n)``
    to ``(...)``. Returns ``(point, resampled)`` of shapes ``(S,)`` and ``(S, n_resamples)``.
    ``ids``: each stratum's number for :func:`resample_indices` (default ``0 .. S - 1``), so that a
    scenario keeps its resamples when others of the run are left out.
    """
    points, resampled = [], []
    for s, data in zip(range(len(strata)) if ids is None else ids, strata):
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] < 1:
            raise ValueError(f"stratum {s} must have shape (rows, seeds) with at least one seed, got {data.shape}")
        index = resample_indices(data.shape[1], s, n_resamples, seed)
        points.append(float(statistic(data)))
        resampled.append(np.asarray(statistic(np.moveaxis(data[:, index], 0, 1)), dtype=float))  # (B, k, n)
    return np.array(points), np.array(resampled)


def percentile_interval(samples: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The percentile interval of bootstrap ``samples`` (last axis): the ``(1 - confidence) / 2`` and
    ``(1 + confidence) / 2`` quantiles, linearly interpolated."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    low, high = np.quantile(_finite(samples, "samples"), [(1 - confidence) / 2, (1 + confidence) / 2], axis=-1)
    return float(low), float(high)


def pareto_front(points: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """Boolean mask of the points ``(n, 2)`` no other point dominates, both criteria minimised."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or np.any(np.isnan(p)):
        raise ValueError(f"points must have shape (n, 2) without NaN, got shape {p.shape}")
    no_worse = np.all(p[:, None, :] <= p[None, :, :], axis=-1)  # [j, i]: j is nowhere worse than i
    better = np.any(p[:, None, :] < p[None, :, :], axis=-1)
    return ~np.any(no_worse & better, axis=0)
