"""Stable-Baselines3 models over a batch, every row computed exactly as in a batch of one.

A policy network's ``nn.Linear`` layers run as one matrix product over the batch, and the BLAS
accumulates a row's dot products in another order for a product of ``n`` rows than for one row
(a matrix-vector kernel against a blocked matrix-matrix kernel): the actions of a batched
``predict`` differ from the row-by-row actions in the last bits of ``float32`` (measured on the
shipped SAC and PPO models: up to 1.5e-6 of the normalized action, ``torch.set_num_threads(1)``
and deterministic algorithms do not change it). Those bits would make the batched scoring
path's numbers differ from the per-episode path's, and depend on how the seeds were batched.

:class:`RowExactSB3` runs the model's own ``predict`` with every ``nn.Linear`` of its network
computed per row: ``bmm`` of ``(n, 1, K)`` rows against the weight (the BLAS's batched product
calls the kernel of a one-row product per row) where that reproduces ``F.linear`` of one row
bit for bit, else a loop of one-row ``F.linear`` calls (small layers, where ``bmm`` takes
PyTorch's own loops). Which of the two a layer uses is checked on seeded random rows when the
model is first wrapped, so that a PyTorch or BLAS upgrade cannot silently break the equality
(it falls back to the loop), and the whole model's batched actions are compared with its
one-row actions on seeded random observations: a network whose other layers (convolutions,
recurrent layers) break the equality makes :func:`row_exact` return ``None``, and scoring
runs that model episode by episode.
"""

from __future__ import annotations

import contextlib
import sys
import types
from collections.abc import Iterator
from typing import Any

import numpy as np

CHECK_BATCHES = (2, 5)  # batch sizes of the equality check of bmm against one-row products
CHECK_SEED = 0


def is_sb3(obj: Any) -> bool:
    """Whether ``obj`` is a Stable-Baselines3 algorithm or policy (without importing SB3 if nobody has)."""
    if "stable_baselines3" not in sys.modules:
        return False
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import BasePolicy

    return isinstance(obj, (BaseAlgorithm, BasePolicy))


def _network(model: Any) -> Any:
    """The ``torch.nn.Module`` whose layers ``predict`` runs: an algorithm's policy, or the policy itself."""
    return getattr(model, "policy", model)


def _bmm_rows(layer: Any, x: Any) -> Any:
    import torch

    out = torch.bmm(x.unsqueeze(1), layer.weight.t().expand(x.shape[0], -1, -1)).squeeze(1)
    return out if layer.bias is None else out + layer.bias


def _loop_rows(layer: Any, x: Any) -> Any:
    import torch
    import torch.nn.functional as F

    return torch.cat([F.linear(row, layer.weight, layer.bias) for row in x.split(1)])


def _bmm_is_row_exact(layer: Any) -> bool:
    """Whether :func:`_bmm_rows` equals one-row ``F.linear`` bit for bit on seeded random rows."""
    import torch
    import torch.nn.functional as F

    generator = torch.Generator().manual_seed(CHECK_SEED)
    with torch.no_grad():
        for n in CHECK_BATCHES:
            x = 3.0 * torch.randn(n, layer.in_features, generator=generator, dtype=layer.weight.dtype)
            rows = torch.cat([F.linear(x[i : i + 1], layer.weight, layer.bias) for i in range(n)])
            if not torch.equal(_bmm_rows(layer, x), rows):
                return False
    return True


def _row_forward(rows: Any) -> Any:
    """An ``nn.Linear.forward`` that computes a batch of 2-D rows with ``rows`` (one row as usual)."""

    def forward(layer: Any, x: Any) -> Any:
        import torch.nn.functional as F

        if x.dim() != 2 or x.shape[0] == 1:
            return F.linear(x, layer.weight, layer.bias)
        return rows(layer, x)

    return forward


class RowExactSB3:
    """An SB3 model's ``predict`` over a batch whose rows are exactly those of one-row calls (module docstring).

    Build it with :func:`row_exact`. ``batched = True`` marks it for :func:`ffarm.evaluation.batched.takes_batches`.
    """

    batched = True

    def __init__(self, model: Any, layers: dict[Any, Any]) -> None:
        self.model = model
        self._forwards = {layer: types.MethodType(_row_forward(rows), layer) for layer, rows in layers.items()}
        self.observation_space = getattr(model, "observation_space", None)
        self.action_space = getattr(model, "action_space", None)

    @contextlib.contextmanager
    def _per_row(self) -> Iterator[None]:
        # This instance's attribute only, until the block ends (set in __dict__: nn.Module.__setattr__ is slow).
        for layer, forward in self._forwards.items():
            layer.__dict__["forward"] = forward
        try:
            yield
        finally:
            for layer in self._forwards:
                layer.__dict__.pop("forward", None)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        if _rows(observation) == 1:  # a batch of one is a one-row product already
            return self.model.predict(
                observation, state=state, episode_start=episode_start, deterministic=deterministic
            )
        with self._per_row():
            return self.model.predict(
                observation, state=state, episode_start=episode_start, deterministic=deterministic
            )


def _probe_observations(space: Any, n: int, rng: np.random.Generator) -> Any:
    """``n`` seeded random observations of a Box or Dict ``space``, batched; ``None`` for other spaces."""
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        parts = {key: _probe_observations(sub, n, rng) for key, sub in space.spaces.items()}
        return None if any(part is None for part in parts.values()) else parts
    if isinstance(space, spaces.Box):
        return np.clip(3.0 * rng.standard_normal((n, *space.shape)), space.low, space.high).astype(space.dtype)
    return None


def _rows(observation: Any) -> int:
    leaf = next(iter(observation.values())) if isinstance(observation, dict) else observation
    return int(np.shape(leaf)[0]) if np.ndim(leaf) >= 2 else 1


def _row(observation: Any, i: int) -> Any:
    return {key: value[i] for key, value in observation.items()} if isinstance(observation, dict) else observation[i]


def _batch_equals_rows(wrapped: RowExactSB3, model: Any) -> bool:
    """Whether ``wrapped``'s batched actions equal ``model``'s one-row actions bit for bit on seeded random observations."""
    rng = np.random.default_rng(CHECK_SEED)
    for n in CHECK_BATCHES:
        observation = _probe_observations(getattr(model, "observation_space", None), n, rng)
        if observation is None:
            return False
        batch, _ = wrapped.predict(observation, episode_start=np.ones(n, dtype=bool), deterministic=True)
        rows = [
            model.predict(_row(observation, i), episode_start=np.ones(1, dtype=bool), deterministic=True)[0]
            for i in range(n)
        ]
        if not np.array_equal(np.asarray(batch), np.stack([np.asarray(r) for r in rows])):
            return False
    return True


def row_exact(model: Any) -> RowExactSB3 | None:
    """``model`` (an SB3 algorithm or policy) as a :class:`RowExactSB3`; ``None`` if its batched
    deterministic actions, even so, differ from its one-row actions on seeded random observations
    of its observation space (another kind of layer, e.g. a recurrent one), or that space is
    neither a Box nor a Dict of Boxes."""
    import torch

    network = _network(model)
    if not isinstance(network, torch.nn.Module):
        return None
    layers = {
        module: _bmm_rows if _bmm_is_row_exact(module) else _loop_rows
        for module in network.modules()
        if isinstance(module, torch.nn.Linear)
    }
    wrapped = RowExactSB3(model, layers)
    return wrapped if _batch_equals_rows(wrapped, model) else None
