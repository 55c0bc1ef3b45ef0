"""Stable-Baselines3 models over a batch: one forward of the network per control period for all rows.

:class:`BatchedSB3` runs the model's own ``predict`` on the whole batch under
``torch.inference_mode`` (no autograd bookkeeping). A policy network's ``nn.Linear`` layers then
run as one matrix product over the batch, and the BLAS accumulates a row's dot products in
another order for ``n`` rows than for one row: a row's action differs from its one-row action
in the last bits of ``float32``. The scoring run takes the batched numbers; the tolerance
(:data:`ACTION_TOLERANCE`, and what it does to an episode's metrics) is in ``docs/protocol.md``
and checked by ``tests/test_batched.py``. (ffarm 0.5.0 computed every layer row by row to be
bit-identical with one-row calls, at about ten times the cost of the whole batched episode.)

The forward runs on one torch thread, whatever the process's setting (restored after each call):
a scoring batch's layers (a few hundred rows by 256 units) take tens of microseconds on one core,
while torch's default of a thread per core, in ``ffarm score``'s worker processes that already
fill every core, made each layer wait for descheduled threads: measured on the 2-core machine
under load, a 301-row forward of a [256, 256] tanh network took 40 ms on two threads and 2.4 ms on
one, with bit-identical outputs. One thread also keeps the numbers independent of the number of
workers and of the machine's cores.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

# Largest difference allowed between a row's batched and one-row action (normalized, in [-1, 1]):
# float32 rounding of the layers' sums, measured up to 1.5e-6 on the shipped models.
ACTION_TOLERANCE = 1e-5


def is_sb3(obj: Any) -> bool:
    """Whether ``obj`` is a Stable-Baselines3 algorithm or policy (without importing SB3 if nobody has)."""
    if "stable_baselines3" not in sys.modules:
        return False
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.policies import BasePolicy

    return isinstance(obj, (BaseAlgorithm, BasePolicy))


class BatchedSB3:
    """An SB3 model's ``predict`` over a batch of observations, in ``torch.inference_mode`` (module docstring).

    ``batched = True`` marks it for :func:`ffarm.evaluation.batched.takes_batches`.
    """

    batched = True

    def __init__(self, model: Any) -> None:
        self.model = model
        self.observation_space = getattr(model, "observation_space", None)
        self.action_space = getattr(model, "action_space", None)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # module docstring; restored below (it is the process's setting)
        try:
            with torch.inference_mode():
                return self.model.predict(
                    observation, state=state, episode_start=episode_start, deterministic=deterministic
                )
        finally:
            torch.set_num_threads(threads)
