"""The SB3 algorithms of ``ffarm train`` and what ffarm changes in them: exploration that does
not wreck the base controller.

The residual starts at exactly zero: the final layer of the actor's mean is zeroed
(:func:`zero_final_layer`), so the deterministic residual of an untrained agent is 0 and its
episodes are the DSC's. The sampling noise is bounded by the residual scale and
``log_std_init``: without gSDE, SAC's log-std head gets zero weights and bias ``log_std_init``
(a state-independent std of ``exp(log_std_init)`` in pre-tanh units); with gSDE its
``log_std`` matrix is set to it. The warm-up steps before ``learning_starts`` sample this
policy instead of SB3's uniform actions over the whole ``[-scale, scale]`` box
(:class:`PolicyWarmup`, ``warmup = "policy"``), and ``actor_burn_in`` keeps the actor's learning
rate at 0 while the critic learns the value of the base controller (:class:`ActorBurnIn`). TD3
uses a small Gaussian action noise, PPO ``log_std_init``. ``tests/test_training.py`` checks how
much an untrained agent's exploring episode departs from the DSC's, against uniform actions.

SB3 has no public hook for either change, so the two mixins override one private method each
(``OffPolicyAlgorithm._sample_action``, ``BaseAlgorithm._update_learning_rate``);
``pyproject.toml`` pins ``stable-baselines3 < 3`` and ``tests/test_sb3_pins.py`` fails when SB3
renames them, changes their parameters or stops calling them.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import NormalActionNoise

from ffarm.files import Kwargs
from ffarm.learning.hyperparams import OFF_POLICY, Plan, TrainingError, check_algorithm


class PolicyWarmup:
    """Mixin for SB3's off-policy algorithms: warm-up steps (before ``learning_starts``) sample the
    current policy -- for a fresh residual agent, the base controller plus a little noise --
    instead of uniform random actions over the whole action box."""

    def _sample_action(self, learning_starts: int, action_noise: Any = None, n_envs: int = 1):
        # SB3 samples uniformly while num_timesteps < learning_starts: tell it warm-up is over.
        return super()._sample_action(0, action_noise, n_envs)  # type: ignore[misc]


class ActorBurnIn:
    """Mixin for SB3's off-policy algorithms: the actor's learning rate is 0 until
    ``actor_burn_in`` environment steps, so that the critic first learns the value of the base
    controller (residual policy learning's burn-in) instead of the actor chasing an untrained
    critic away from it. Everything else (critic, entropy coefficient) trains as usual."""

    actor_burn_in: int = 0

    def _update_learning_rate(self, optimizers: Any) -> None:
        # SB3's train() sets every optimizer's rate here, just before its gradient steps.
        super()._update_learning_rate(optimizers)  # type: ignore[misc]
        if self.num_timesteps < self.actor_burn_in:  # type: ignore[attr-defined]
            for group in self.actor.optimizer.param_groups:  # type: ignore[attr-defined]
                group["lr"] = 0.0


def algorithm_class(algo: str, warmup: str = "uniform", actor_burn_in: int = 0) -> type[BaseAlgorithm]:
    """The SB3 class of ``algo``, with :class:`PolicyWarmup` when ``warmup == "policy"`` and
    :class:`ActorBurnIn` when ``actor_burn_in > 0`` (off-policy algorithms only).

    Saved models are plain SB3 files: ``SAC.load`` reads them, whichever class trained them.
    """
    algo = check_algorithm(algo)
    cls = getattr(stable_baselines3, algo.upper())
    if algo not in OFF_POLICY:
        return cls
    mixins = ((PolicyWarmup,) if warmup == "policy" else ()) + ((ActorBurnIn,) if actor_burn_in > 0 else ())
    if not mixins:
        return cls
    # type() of three arguments is typed as returning a plain type; this one subclasses cls
    return cast(
        type[BaseAlgorithm],
        type(cls.__name__, (*mixins, cls), {"__module__": __name__, "actor_burn_in": int(actor_burn_in)}),
    )


def _policy_kwargs(kwargs: Kwargs) -> Kwargs:
    """Turn the readable ``policy_kwargs`` of the file into SB3's (``activation_fn = "ReLU"`` -> ``torch.nn.ReLU``)."""
    out = dict(kwargs)
    if isinstance(out.get("activation_fn"), str):
        name = out["activation_fn"]
        if not isinstance(getattr(torch.nn, name, None), type):
            raise TrainingError(f"hyperparameter policy_kwargs.activation_fn: torch.nn has no {name!r}")
        out["activation_fn"] = getattr(torch.nn, name)
    return out


def _last_linear(module: torch.nn.Module) -> torch.nn.Linear:
    """The last ``torch.nn.Linear`` of ``module`` (itself, or the last one inside a ``Sequential``)."""
    layers = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    if not layers:
        raise TypeError(f"no linear layer in {module}")
    return layers[-1]


def zero_final_layer(model: Any, log_std_init: float | None = None) -> None:
    """Zero the actor's last layer so that the deterministic action is exactly 0 (the base controller alone).

    SAC: the mean head ``actor.mu``; without gSDE the log-std head gets zero weights and bias
    ``log_std_init`` (a state-independent initial std), with gSDE ``actor.log_std`` is set to
    it. TD3: the last linear layer of ``actor.mu``, copied to the target actor. PPO: the
    ``action_net``, and ``log_std`` set to ``log_std_init``.
    """
    with torch.no_grad():
        if isinstance(model, SAC):
            actor = model.policy.actor
            mean = _last_linear(actor.mu)  # a Linear, or Linear + Hardtanh with gSDE
            mean.weight.zero_()
            mean.bias.zero_()
            if log_std_init is not None:
                if isinstance(actor.log_std, torch.nn.Linear):
                    actor.log_std.weight.zero_()
                    actor.log_std.bias.fill_(log_std_init)
                else:
                    actor.log_std.fill_(log_std_init)
        elif isinstance(model, TD3):
            last = _last_linear(model.policy.actor.mu)
            last.weight.zero_()
            last.bias.zero_()
            model.policy.actor_target.load_state_dict(model.policy.actor.state_dict())
        elif isinstance(model, PPO):
            action_net = _last_linear(model.policy.action_net)  # itself: a Linear
            action_net.weight.zero_()
            action_net.bias.zero_()
            if log_std_init is not None:
                model.policy.log_std.fill_(log_std_init)
        else:
            raise TypeError(f"zero_final_layer supports SAC, TD3 and PPO, got {type(model).__name__}")


def build_model(plan: Plan, env: Any, tensorboard_log: str | None = None) -> Any:
    """A fresh SB3 model for ``plan`` on ``env``, seeded, on the CPU, its residual zeroed if asked."""
    kwargs = dict(plan.algo_kwargs)
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = _policy_kwargs(kwargs["policy_kwargs"])
    if plan.action_noise is not None:
        kwargs["action_noise"] = NormalActionNoise(np.zeros(2), float(plan.action_noise["sigma"]) * np.ones(2))
    cls = algorithm_class(plan.config.algo, plan.warmup, plan.actor_burn_in)
    try:
        model = cls(env=env, seed=plan.sb3_seed, device="cpu", verbose=0, tensorboard_log=tensorboard_log, **kwargs)
    except (TypeError, ValueError, AssertionError) as err:
        raise TrainingError(f"{cls.__name__} rejected the hyperparameters: {type(err).__name__}: {err}") from None
    if plan.zero_init:
        zero_final_layer(model, plan.log_std_init)
    return model


def load_model(plan: Plan, path: Any, env: Any, tensorboard_log: str | None = None) -> Any:
    """A checkpoint of ``plan``'s run, loaded into the class that trains it (warm-up, burn-in)."""
    return algorithm_class(plan.config.algo, plan.warmup, plan.actor_burn_in).load(
        path, env=env, device="cpu", tensorboard_log=tensorboard_log
    )
