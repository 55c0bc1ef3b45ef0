"""The two private Stable-Baselines3 methods ffarm overrides (``ffarm.learning.algorithms``):
they still exist with the parameters we override, SB3 still calls them, and our overrides
take effect. A failure here means SB3 changed them: update the mixins (and the pin in
``pyproject.toml``)."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from ffarm.learning import algorithms, envs, hyperparams

OVERRIDES = [  # (SB3 class defining the method, its name, our mixin)
    (OffPolicyAlgorithm, "_sample_action", algorithms.PolicyWarmup),
    (BaseAlgorithm, "_update_learning_rate", algorithms.ActorBurnIn),
]


def parameter_names(function) -> list[str]:
    return list(inspect.signature(function).parameters)


@pytest.mark.parametrize("owner, name, mixin", OVERRIDES, ids=[name for _, name, _ in OVERRIDES])
def test_overridden_methods_exist_with_our_parameters(owner, name, mixin) -> None:
    assert name in vars(owner), f"SB3's {owner.__name__} no longer defines {name}"
    assert parameter_names(getattr(owner, name)) == parameter_names(getattr(mixin, name))


def test_sb3_still_calls_them_where_we_rely_on_it() -> None:
    """The warm-up decision happens in ``_sample_action`` during rollout collection, and
    ``train()`` sets the learning rates in ``_update_learning_rate`` before its gradient steps."""
    assert "self._sample_action(" in inspect.getsource(OffPolicyAlgorithm.collect_rollouts)
    for cls in (SAC, TD3):
        source = inspect.getsource(cls.train)
        assert source.index("self._update_learning_rate(") < source.index(".step()"), cls.__name__


def small_plan(tmp_path: Path, *overrides: str) -> hyperparams.Plan:
    table = [
        "n_envs=1",
        "vec_env=dummy",
        "env.duration=1.0",
        "batch_size=32",
        "buffer_size=1000",
        "policy_kwargs.net_arch=[16,16]",
        "eval_freq=100000",
        "checkpoint_freq=100000",
        *overrides,
    ]
    return hyperparams.make_plan(hyperparams.TrainConfig(out=str(tmp_path), overrides=table, progress=False))


@pytest.mark.parametrize("warmup", ["policy", "uniform"])
def test_warmup_samples_the_zeroed_policy_not_uniform_actions(warmup: str, tmp_path: Path) -> None:
    """Before ``learning_starts``, the replay buffer's actions are the untrained policy's (a
    zero residual; its noise std is exp(-20)) with ``warmup = "policy"``, and SB3's uniform
    samples over [-1, 1] otherwise."""
    plan = small_plan(tmp_path, f"warmup={warmup!r}", "log_std_init=-20.0", "learning_starts=1000", "action_repeat=1")
    env = envs.plan_vec(plan, plan.train_env_kwargs, 1)
    model = algorithms.build_model(plan, env)
    model.learn(200)
    actions = model.replay_buffer.actions[:200, 0]
    observations = model.replay_buffer.observations[:200, 0]
    env.close()
    policy_action, _ = model.predict(observations, deterministic=True)
    np.testing.assert_array_equal(policy_action, 0.0)
    if warmup == "policy":
        np.testing.assert_allclose(actions, policy_action, atol=1e-6)
    else:
        assert np.all(np.abs(actions) <= 1.0) and np.std(actions) > 0.4  # uniform on [-1, 1]: std 0.577


def test_actor_burn_in_sets_the_actors_learning_rate_to_zero(tmp_path: Path) -> None:
    """During the burn-in SB3's ``train()`` runs with the actor's learning rate at 0 and the
    critic's at the configured rate; after it, both learn."""
    plan = small_plan(tmp_path, "learning_starts=50", "actor_burn_in=150", "learning_rate=0.001", "action_repeat=1")
    env = envs.plan_vec(plan, plan.train_env_kwargs, 1)
    model = algorithms.build_model(plan, env)
    model.learn(100)
    rates = lambda optimizer: {group["lr"] for group in optimizer.param_groups}  # noqa: E731
    assert rates(model.actor.optimizer) == {0.0} and rates(model.critic.optimizer) == {0.001}
    model.learn(100, reset_num_timesteps=False)
    assert rates(model.actor.optimizer) == {0.001}
    env.close()
