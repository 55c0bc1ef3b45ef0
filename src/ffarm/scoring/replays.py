"""The replays of a scoring run: which episodes a report shows, their frames, and the files that keep them.

A report's policy page replays, per scenario, its median and its worst episode by ``p_pos``
(:func:`chosen_seeds`). Drawing the arm needs the true configuration
``g = (x0, y0, th0, q1, q2)``, which the stored series do not keep (it would grow every episode's
file for the few a report shows). So the batch that scores every seed of a (policy, scenario)
samples ``g`` as it runs (:func:`ffarm.evaluation.batched.rollout_batch` with
``configuration=True``), picks the two episodes by the same rule, and writes their
:func:`frames` to ``OUT/report/replays/<episode>.json`` (:func:`write_replay`) under the
episode's ``config_hash``. The report (:mod:`ffarm.report.replay`) reads them there and reruns
only what is missing or stale (e.g. after a resumed run whose batches held some seeds only).
Nothing here changes an episode's numbers.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ffarm.evaluation.rollout import Episode
from ffarm.files import Json, atomic_write, json_bytes
from ffarm.physics import plant

MAX_FRAMES = 400  # frames kept per replay (the page's animation and traces)
REPLAY_FOLDER = Path("report") / "replays"  # under a scoring run's --out


def chosen_seeds(p_pos: Mapping[int, float]) -> dict[str, int]:
    """The episodes a policy page replays, from each seed's ``p_pos``: the median and the worst
    (ties broken by the seed), only the median when the worst is as good (e.g. a deterministic scenario)."""
    ranked = sorted(p_pos.items(), key=lambda item: (item[1], item[0]))
    if not ranked:
        return {}
    median, worst = ranked[(len(ranked) - 1) // 2], ranked[-1]
    return {"median": median[0]} if median[1] == worst[1] else {"median": median[0], "worst": worst[0]}


def frames(
    episode: Episode,
    rows: np.ndarray,
    robot: plant.RobotParams,
    seed: int,
    stride: int,
    stored_ee: np.ndarray | None = None,
) -> Json:
    """An episode's frames as JSON-ready lists (at most :data:`MAX_FRAMES`), from its true configurations
    ``rows`` ``(N + 1, 5)`` and ``robot``: ``t`` (s), ``base`` (x, y, th0), ``joints`` (joint 1, joint 2,
    end-effector; m), ``target`` (m), ``error`` (m), ``voltage`` (V, per period, so one fewer) and
    ``base_size`` (m); ``matches``: whether the end-effector path, every ``stride``-th sample, equals
    ``stored_ee`` (the stored series' ``ee_pos``), ``None`` without one."""
    n = len(episode.ee_pos)
    matches = None
    if stored_ee is not None and len(stored_ee):
        rerun = episode.ee_pos[::stride].astype(np.float32)
        matches = bool(rerun.shape == stored_ee.shape and np.allclose(rerun, stored_ee, atol=1e-5))
    step = max(1, int(np.ceil(n / MAX_FRAMES)))
    keep = np.arange(0, n, step)
    voltage, shown = episode.signals.voltage, rows[keep[keep < len(rows)]]
    return {
        "seed": seed,
        "t": np.round(episode.time[keep], 4).tolist(),
        "base": np.round(shown[:, :3], 5).tolist(),
        "joints": np.round(plant.joint_positions(robot, shown) if len(shown) else shown, 5).tolist(),
        "target": np.round(episode.target_pos[keep], 5).tolist(),
        "error": np.round(episode.signals.position_error[keep], 6).tolist(),
        "voltage": np.round(voltage[keep[keep < len(voltage)]], 3).tolist(),
        "voltage_bound": episode.signals.voltage_bound,
        "base_size": float(robot.b0),
        "failed": episode.signals.failed,
        "termination_reason": episode.signals.termination_reason,
        "matches": matches,
    }


def batch_replays(episodes: Mapping[int, Episode], p_pos: Mapping[int, float], stride: int) -> dict[int, Json]:
    """The frames of the episodes a report shows (:func:`chosen_seeds` of ``p_pos``) among one cell's
    whole set of ``episodes`` (by seed, sampled with their configuration), by seed."""
    out = {}
    for seed in dict.fromkeys(chosen_seeds(p_pos).values()):
        episode = episodes[seed]
        assert episode.configuration is not None  # sampled by the batch
        ee = episode.ee_pos[::stride].astype(np.float32)
        out[seed] = frames(episode, np.asarray(episode.configuration), episode.robot, seed, stride, ee)
    return out


def replay_path(out: Path, key: str) -> Path:
    """Where a scoring run in ``out`` keeps the replay of the episode whose file stem is ``key``."""
    return out / REPLAY_FOLDER / f"{key}.json"


def write_replay(path: Path, config_hash: str | None, replay: Json) -> None:
    atomic_write(path, json_bytes({"config_hash": config_hash, "replay": replay}))


def read_replay(path: Path, config_hash: str | None) -> Any:
    """The replay kept at ``path`` for the episode of ``config_hash``; ``None`` when absent, unreadable or of another episode."""
    try:
        cached = json.loads(path.read_text())
        return cached["replay"] if config_hash is not None and cached.get("config_hash") == config_hash else None
    except (OSError, ValueError, AttributeError, KeyError, TypeError):
        return None
