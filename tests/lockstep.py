"""Two SB3 VecEnvs stepped side by side with the same actions: the native batch against SB3's
``DummyVecEnv`` of single environments (tests of ``ffarm.learning.sb3``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def run_in_lockstep(
    batched: Any,
    dummy: Any,
    steps: int,
    *,
    action_bound: float = 1.0,
    rtol: float = 1e-6,
    keep: Any = slice(None),
    check_info: Callable[[dict, dict], None] | None = None,
) -> int:
    """Step ``batched`` and ``dummy`` ``steps`` times with the same uniform actions in
    ``[-action_bound, action_bound]`` (generator seed 0) and assert that they agree: observations
    and dones exactly, rewards to ``rtol``, which environments ended, and the entries ``keep`` of
    their terminal observations exactly; ``check_info(batched_info, dummy_info)`` adds checks of
    each environment's info. Returns the number of episode ends."""
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        actions = rng.uniform(-action_bound, action_bound, size=(batched.num_envs, 2)).astype(np.float32)
        obs_b, rew_b, done_b, info_b = batched.step(actions)
        obs_d, rew_d, done_d, info_d = dummy.step(actions)
        np.testing.assert_array_equal(obs_b, obs_d)
        np.testing.assert_allclose(rew_b, rew_d, rtol=rtol)
        np.testing.assert_array_equal(done_b, done_d)
        for b, d in zip(info_b, info_d):
            assert ("terminal_observation" in b) == ("terminal_observation" in d)
            if check_info is not None:
                check_info(b, d)
            if "terminal_observation" in d:
                ends += 1
                np.testing.assert_array_equal(b["terminal_observation"][keep], d["terminal_observation"][keep])
    return ends
