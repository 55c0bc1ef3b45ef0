"""A mixture of scenarios as one simulation batch: every episode runs a member drawn at its reset.

:class:`MixtureBatch` has :class:`~ffarm.environments.batch.ArmBatch`'s interface for a
configuration with a ``mixture`` (:class:`ffarm.environments.config.EnvConfig`: members, their
weights, the settings they share). It holds one ``ArmBatch`` of ``n`` rows per member and
``member[i]``, the member row ``i`` runs this episode. The member batches share their row
arrays (``P``, ``S``, ``U``, ``steps``, ``params``, ``payloads``: the ``share`` argument of
``ArmBatch``), and each writes only the rows it runs, so these arrays hold every row's values
of its own member, whatever reads them (the shells, the wrappers, the evaluation loops).
:func:`make_batch` builds the batch a configuration needs; the single and the vector
environment use it.

## Draws

At each reset of row ``i``, from row ``i``'s generator: first its member, one draw of
``Generator.choice(len(members), p=weights / sum(weights))``; then the member's own draws, in
the member's order (:mod:`ffarm.environments.batch`: parameter factors, payload, initial joint
offsets, then observation noise at every step). A mixture of one member draws no member, so it
runs exactly its member's episodes (``tests/test_mixture.py``). Row ``i`` seeded with ``s``
thus reproduces a single environment seeded with ``s`` (the vector environment's equivalence).
A reset that names each row's member (the vector environment's ``options["member"]``) draws
none either: row ``i`` then runs exactly the episode of its member's own environment seeded
alike (how ``ffarm score`` runs several scenarios of one policy as one batch).

A step runs each member's batch on its own rows (``active & (member == k)``) and merges the
observations, auxiliary rows and termination codes: one kernel call per member present. When the
rows run their members in contiguous ranges, ordered by member (how ``ffarm score`` resets a
merged batch), one call of :func:`ffarm.physics.kernels.step_members` steps them all, each row with
its member's tables and settings: the same numbers, without a Python round per member.

## Overrides

An argument given over a mixture's (``gym.make("FreeFloatingArmTrainMix-v0", param_spread=0)``,
``gym.make_vec``, :meth:`ffarm.environments.registration.Scenario.make`, ``ffarm train --set env.KEY=...``)
applies to **every member**, over the member's own value (:func:`with_overrides`): without this
rule the members that set ``param_spread`` themselves (every one of ``train-mix``) would keep
theirs, and an override would reach only some members, silently. The shared settings
(:data:`~ffarm.environments.config.SHARED_KEYS`) are the mixture's own and reach every member
anyway. The registered ids are built through :mod:`ffarm.environments.registered`, which
applies the rule; ``FreeFloatingArmEnv(mixture=..., **arguments)`` itself takes its other
arguments as the defaults of the members that do not set them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any, cast

import numpy as np

from ffarm.environments.batch import ArmBatch, actions_array
from ffarm.environments.config import SHARED_KEYS, EnvConfig, MixtureMember
from ffarm.physics import kernels, layout


class MixtureBatch:
    """``n`` rows of the mixture configured by ``config`` (module docstring).

    ``member`` (n,): the member index of each row's episode (0 before the first reset);
    ``names``: the members' names; ``probabilities``: their weights over the total.
    """

    def __init__(self, config: EnvConfig, n: int) -> None:
        if config.mixture is None:
            raise ValueError("MixtureBatch needs a configuration with a mixture; ArmBatch runs one without")
        self.config = config
        self.n = n
        first = ArmBatch(config.members[0], n)
        self.batches = [first] + [ArmBatch(member, n, share=first) for member in config.members[1:]]
        self.P, self.S, self.U, self.steps = first.P, first.S, first.U, first.steps
        self.params, self.payloads = first.params, first.payloads
        self.member = np.zeros(n, dtype=np.int64)
        mixture = cast(tuple[MixtureMember, ...], config.mixture)  # EnvConfig converts the mappings to members
        self.names = tuple(m.name for m in mixture)
        weights = np.array([m.weight for m in mixture])
        self.probabilities = weights / weights.sum()
        self._ranges: tuple[np.ndarray, np.ndarray] | None = None  # each member's rows first..last-1, when sorted
        self._tables: tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray] | None = None  # stacked, per member
        # the members whose step does more than the kernel: noise draws, a payload's grasp, the sensor stage
        self._staged = [
            k for k, b in enumerate(self.batches) if b.config.obs_noise or b._grasp_step >= 0 or b.sensors is not None
        ]

    def config_of(self, i: int) -> EnvConfig:
        """The configuration of row ``i``'s member this episode."""
        return self.batches[self.member[i]].config

    def set_max_steps(self, max_steps: int) -> None:
        """Charge a termination up to ``max_steps`` periods, in every member."""
        for batch in self.batches:
            batch.set_max_steps(max_steps)
        self._tables = None  # the stacked settings hold the members' cfg

    def reset_rows(
        self,
        rows: np.ndarray,
        rngs: Sequence[np.random.Generator],
        states: Sequence[np.ndarray | None] | None = None,
        members: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw each row's member (or take it from ``members``, one index per row of ``rows``: then
        the row draws no member, and runs exactly its member's episode), then start its episode in
        that member's batch (:meth:`ArmBatch.reset_rows`)."""
        rows = np.asarray(rows, dtype=np.int64)
        if members is not None:
            self.member[rows] = members
        elif len(self.batches) > 1:
            self.member[rows] = [rng.choice(len(self.batches), p=self.probabilities) for rng in rngs]
        member = self.member
        if len(self.batches) > 1 and np.all(member[1:] >= member[:-1]):
            every = np.arange(len(self.batches))
            self._ranges = np.searchsorted(member, every, "left"), np.searchsorted(member, every, "right")
        else:
            self._ranges = None
        obs = np.empty((len(rows), layout.OBS_SIZE))
        aux = np.empty((len(rows), layout.AUX_SIZE))
        for k, batch in enumerate(self.batches):
            mine = np.flatnonzero(self.member[rows] == k)
            if mine.size:
                obs[mine], aux[mine] = batch.reset_rows(
                    rows[mine], [rngs[int(j)] for j in mine], None if states is None else [states[int(j)] for j in mine]
                )
        return obs, aux

    def step(
        self, actions: np.ndarray, rngs: Sequence[np.random.Generator], active: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance the ``active`` rows (all by default), each in its member's batch (:meth:`ArmBatch.step`)."""
        actions = actions_array(actions, (self.n, 2), "actions")
        active = np.ones(self.n, dtype=np.bool_) if active is None else active
        if not np.all(np.isfinite(actions[active])):  # before any member steps: a refused step changes nothing
            self.batches[0]._refuse(actions)  # ArmBatch's own message
        out = (np.empty((self.n, layout.OBS_SIZE)), np.empty((self.n, layout.AUX_SIZE)))  # each member writes its rows
        if self._ranges is not None and (fused := self._step_ranges(actions, rngs, active, out)) is not None:
            return *out, fused
        codes = np.full(self.n, layout.NOT_DONE, dtype=np.int8)  # as ArmBatch leaves rows not stepped
        for k, batch in enumerate(self.batches):
            mine = active & (self.member == k)
            if mine.any():
                codes[mine] = batch.step(actions, rngs, mine, out)[2][mine]
        return *out, codes

    def _step_ranges(
        self,
        actions: np.ndarray,
        rngs: Sequence[np.random.Generator],
        active: np.ndarray,
        out: tuple[np.ndarray, np.ndarray],
    ) -> np.ndarray | None:
        """The step of rows sorted by member: one :func:`~ffarm.physics.kernels.step_members` call (module
        docstring); the codes, or ``None`` (nothing done) when a member's tables must grow first (the per-member
        step grows them)."""
        assert self._ranges is not None
        first, last = self._ranges
        key = tuple(id(batch.targets) for batch in self.batches)
        if self._tables is None or self._tables[0] != key:
            if len({batch.targets.shape for batch in self.batches}) != 1:
                return None
            stack = lambda name: np.stack([getattr(batch, name) for batch in self.batches])  # noqa: E731
            self._tables = key, stack("targets"), stack("disturbances"), stack("cfg")
        _, targets, disturbances, cfg = self._tables
        if np.any(self.steps[active] + 1 >= targets.shape[1]):  # before any draw: the per-member step does it all
            return None
        mine = {k: np.zeros(self.n, dtype=np.bool_) for k in self._staged}
        for k, rows in mine.items():
            rows[first[k] : last[k]] = active[first[k] : last[k]]
            self.batches[k].before_kernel(actions, rngs, rows)
        codes = np.empty(self.n, dtype=np.int8)
        status = kernels.step_members(
            self.P, self.S, self.U, self.steps, actions, active, targets, disturbances, cfg, self.batches[0].noise,
            *out, codes, first, last,
        )  # fmt: skip
        assert status == kernels.STEP_OK  # the actions were checked finite and the tables long enough
        for k, rows in mine.items():
            self.batches[k].after_kernel(out[0], rows)
        return codes


def make_batch(config: EnvConfig, n: int) -> ArmBatch | MixtureBatch:
    """The simulation batch of ``n`` rows of ``config``: a :class:`MixtureBatch` for a mixture."""
    return ArmBatch(config, n) if config.mixture is None else MixtureBatch(config, n)


MEMBER_KEYS = tuple(f.name for f in fields(EnvConfig) if f.init and f.name not in (*SHARED_KEYS, "mixture"))


def with_overrides(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """Environment arguments ``kwargs`` with, on a mixture whose members are mappings, every top-level
    argument of :data:`MEMBER_KEYS` moved into every member, over its own (module docstring); others as given."""
    mixture = kwargs.get("mixture")
    given = {key: value for key, value in kwargs.items() if key in MEMBER_KEYS}
    if not mixture or not given or isinstance(mixture, (str, bytes, Mapping)) or not isinstance(mixture, Sequence):
        return dict(kwargs)  # not a mixture (or a malformed one: EnvConfig says what is wrong)
    members = [{**member, **given} if isinstance(member, Mapping) else member for member in mixture]
    return {**{key: value for key, value in kwargs.items() if key not in given}, "mixture": members}


__all__ = ["MixtureBatch", "make_batch", "with_overrides"]
