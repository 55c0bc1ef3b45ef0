"""The leaderboard's tracks: which scenarios are ranked together, against which reference, at which actuation budget.

A policy is compared only with policies that get the same sensors and the same actuation, so
the suite is split into tracks, each with its own aggregate, reference and energy budget:

| Track | Scenarios (shipped) | What a policy observes and drives | Reference |
|-------|---------------------|-----------------------------------|-----------|
| ``state`` | paper-spread, paper-disturbed, uncertain, tumbling, figure8, payload | everything the paper's controller measures (Remark 2), the 250-V ideal drive | ``dsc`` |
| ``output-feedback`` | no-velocity | positions, torques, the target and time | ``dsc-observer`` |
| ``hardware`` | realistic | a drive or sensor model: voltage and current limits, encoders, delay, noise | ``dsc`` |
| ``spatial`` | spatial-circle, spatial-figure8, spatial-uncertain, spatial-tumbling, spatial-payload | ``FreeFloatingArm3D-v0``: a 6-DoF base and a 7-joint arm, its full Dict observation, 48-V ideal drive | ``dsc`` (the spatial DSC, :class:`ffarm.control.spatial.SpatialDSC`) |

A spec names its track (``track = "state"``; a spatial one must: ``track = "spatial"``); a spec without one is placed by
:func:`track_of`: an observation other than the full one -> ``output-feedback``; else a drive
or sensor model (a current limit, encoders, a measurement delay, sensor noise, a voltage limit
other than the default 250 V) -> ``hardware``; else ``state``. A scenario's reference is the
one its spec names, else its track's; all ranked scenarios of a track must share the
observation and the reference (:func:`tracks_of` refuses a track that mixes them, naming the
spec and the key). A spec with ``ranked = false`` (the paper's exact case, ``paper``) is
scored and shown in its track's table, outside its aggregate.

## The actuation budget

A tracking score alone rewards effort: a controller with ten times the gains tracks better and
spends far more. Each track therefore has an energy budget relative to its reference,
:data:`ENERGY_BUDGET` = 2 by default: on each ranked scenario of the track, a policy's median
energy ``int ||u||^2 dt`` over the scenario's seeds must be at most twice the reference's median
on the same seeds (:func:`energy_ratio`). The medians are robust to a few outlying seeds; a
failed episode counts at full voltage on both motors for the whole horizon
(:mod:`ffarm.evaluation.metrics`), so failing never saves energy. The headline ranking of a
track is within its budget (:mod:`ffarm.scoring.leaderboard`); ``ffarm tune`` holds trials
to the same bound (an Optuna constraint).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ffarm.environments.config import EnvConfig
from ffarm.environments.registration import TRACKS, Scenario
from ffarm.evaluation.errors import UsageError
from ffarm.scoring.records import EpisodeRecord

ENERGY_BUDGET = 2.0  # a policy's median energy per scenario, at most this times its track reference's
DEFAULT_VOLTAGE = EnvConfig().max_voltage  # V: the ideal drive of the state track
TRACK_REFERENCES = {"state": "dsc", "output-feedback": "dsc-observer", "hardware": "dsc", "spatial": "dsc"}
TRACK_DESCRIPTIONS = {
    "state": "full state, 250-V ideal drive",
    "output-feedback": "positions, torques, target and time only",
    "hardware": "48-V current-limited drive, encoders, delay, noise",
    "spatial": "6-DoF base and 7-joint arm (FreeFloatingArm3D-v0), full state, 48-V ideal drive",
}
assert set(TRACK_REFERENCES) == set(TRACKS) == set(TRACK_DESCRIPTIONS)


@dataclass(frozen=True)
class Track:
    """One track of a scoring run: its ranked ``scenarios``, the ``unranked`` ones shown beside them,
    its ``reference`` policy and its ``energy_budget`` (a factor of the reference's median energy)."""

    name: str
    scenarios: tuple[str, ...]
    unranked: tuple[str, ...]
    reference: str
    energy_budget: float = ENERGY_BUDGET

    @property
    def description(self) -> str:
        return TRACK_DESCRIPTIONS[self.name]


def track_of(scenario: Scenario) -> str:
    """The track of ``scenario``: the one its spec names, else placed by its observation and drive (module docstring)."""
    if scenario.track is not None:
        return scenario.track
    config = EnvConfig(**scenario.kwargs)
    if config.observation != "full":
        return "output-feedback"
    hardware = (
        config.current_limit != np.inf
        or config.encoder_resolution
        or config.measurement_delay
        or config.obs_noise
        or config.max_voltage != DEFAULT_VOLTAGE
    )
    return "hardware" if hardware else "state"


def reference_of(scenario: Scenario) -> str:
    """The policy that normalises ``scenario``'s scores: its spec's ``reference``, else its track's."""
    return scenario.reference or TRACK_REFERENCES[track_of(scenario)]


def tracks_of(scenarios: Sequence[Scenario]) -> list[Track]:
    """The tracks of ``scenarios`` in :data:`~ffarm.environments.registration.TRACKS` order (only those with a
    scenario); :class:`UsageError` when a track's scenarios disagree on the observation or the reference."""
    tracks = []
    for name in TRACKS:
        members = [s for s in scenarios if track_of(s) == name]
        if not members:
            continue
        ranked = [s for s in members if s.ranked]
        first = ranked[0] if ranked else members[0]
        for scenario in members:
            for key, get in (("observation", _observation), ("reference", reference_of)):
                if get(scenario) != get(first):
                    raise UsageError(
                        f"scenario spec {scenario.path or scenario.name}: track {name!r} ranks scenarios of one {key}: "
                        f"{scenario.name} has {get(scenario)!r}, {first.name} has {get(first)!r}; set its track "
                        f"(key 'track', one of {', '.join(TRACKS)}) or its {key}"
                    )
        tracks.append(
            Track(
                name, tuple(s.name for s in ranked), tuple(s.name for s in members if not s.ranked), reference_of(first)
            )
        )
    return tracks


def _observation(scenario: Scenario) -> tuple[str, ...]:
    if scenario.spatial:  # FreeFloatingArm3D-v0 has one observation
        return ("spatial",)
    return EnvConfig(**scenario.kwargs).observation_keys


def energy_ratio(mine: Sequence[float], reference: Sequence[float]) -> float:
    """A policy's median energy over its reference's, on the same seeds (module docstring)."""
    ref = float(np.median(reference))
    return float(np.median(mine)) / ref if ref > 0 else float("inf")


def energy_ratios(records: Sequence[EpisodeRecord], policy: str, references: Mapping[str, str]) -> dict[str, float]:
    """Per scenario of ``references`` (scenario -> its reference policy) where ``policy`` ran: :func:`energy_ratio`."""
    energy: dict[tuple[str, str], list[float]] = {}
    for r in records:
        energy.setdefault((r.policy, r.scenario), []).append(r.number("energy"))
    return {
        scenario: energy_ratio(energy[policy, scenario], energy[reference, scenario])
        for scenario, reference in references.items()
        if (policy, scenario) in energy
    }
