"""The environments of a training run: the wrapper chain between the scenario's environment and
the agent, and the SB3 ``VecEnv`` the agent trains on.

The chain is written to the trained folder's ``policy.toml`` (``[[wrappers]]``), so
``ffarm score`` and the periodic evaluations put exactly the training wrappers around the
scenario's environment (:func:`ffarm.policies.sources.apply_wrappers`).

``vec_env = "native"`` trains on one compiled batch (:mod:`ffarm.learning.sb3`): the vector
environment and, for a residual agent, the base controller batched as well
(:class:`ffarm.learning.sb3.ResidualSB3VecEnv`), which steps about 39x faster than SB3's
``DummyVecEnv`` of residual wrappers at 64 environments (``ffarm bench``). On a spatial scenario the
chain holds :class:`ffarm.learning.spatial.SpatialResidualWrapper` and the native batch is
:class:`ffarm.learning.spatial.SpatialResidualSB3VecEnv`.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym

from ffarm.environments.registration import Scenario
from ffarm.files import Kwargs
from ffarm.learning.hyperparams import RESIDUAL_WRAPPER, SPATIAL_RESIDUAL_WRAPPER, Plan
from ffarm.policies import apply_wrappers

ACTION_REPEAT = "ffarm.environments.wrappers:ActionRepeat"
FLAT_OBSERVATION = "ffarm.environments.wrappers:FlatObservation"
RESIDUAL_WRAPPERS = (RESIDUAL_WRAPPER, SPATIAL_RESIDUAL_WRAPPER)  # the wrappers that take the reward terms
Chain = list[tuple[str, Kwargs]]  # (module:attribute, kwargs) pairs, innermost first


def wrapper_chain(
    base: str | None, residual_kwargs: Kwargs | None, action_repeat: int = 1, spatial: bool = False
) -> Chain:
    """The wrappers, innermost first, between the scenario's env and the agent: the residual
    wrapper on ``base`` (the spatial one on a ``spatial`` scenario; or, from scratch, the flat
    view), then the action repeat if > 1."""
    residual = SPATIAL_RESIDUAL_WRAPPER if spatial else RESIDUAL_WRAPPER
    chain = [(FLAT_OBSERVATION, {})] if base is None else [(residual, {"base": base, **(residual_kwargs or {})})]
    if action_repeat > 1:
        chain.append((ACTION_REPEAT, {"repeat": action_repeat}))
    return chain


def policy_wrappers(plan: Plan) -> Chain:
    """The plan's :func:`wrapper_chain`: ``policy.toml``'s ``[[wrappers]]`` and the evaluations' wrappers."""
    return wrapper_chain(plan.config.base, plan.residual_kwargs, plan.action_repeat, plan.scenario.spatial)


def build_env(
    scenario: Scenario,
    env_kwargs: Kwargs,
    chain: Sequence[tuple[str, Kwargs]],
    reward_terms: dict[str, float] | None = None,
) -> gym.Env:
    """One training environment: the scenario's env inside ``chain``; ``reward_terms`` are the
    residual wrapper's training-only reward terms."""
    chain = [
        (target, {**kwargs, **(reward_terms or {})} if target in RESIDUAL_WRAPPERS else kwargs)
        for target, kwargs in chain
    ]
    return apply_wrappers(scenario.make(**env_kwargs), chain)


def make_vec(
    scenario: Scenario,
    env_kwargs: Kwargs,
    n_envs: int,
    chain: Sequence[tuple[str, Kwargs]],
    monitor_dir: Path | None = None,
    vec_env: str = "dummy",
    reward_terms: dict[str, float] | None = None,
):
    """An SB3 ``VecEnv`` of ``n_envs`` Monitor-wrapped :func:`build_env` environments (unseeded:
    the algorithm seeds it), or with ``vec_env = "native"`` the same as one compiled batch."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    if monitor_dir is not None:
        monitor_dir.mkdir(parents=True, exist_ok=True)
    if vec_env == "native" and scenario.spatial:  # the spatial batch (ffarm.learning.spatial)
        from ffarm.learning.spatial import SpatialResidualSB3VecEnv, make_spatial_vector

        rows = make_spatial_vector(n_envs, **{**scenario.kwargs, **env_kwargs})
        residual: Kwargs = {**dict(chain)[SPATIAL_RESIDUAL_WRAPPER], **(reward_terms or {})}  # no action repeat
        spatial = SpatialResidualSB3VecEnv(rows, **residual)
        return VecMonitor(spatial, None if monitor_dir is None else str(monitor_dir / "native"))
    if vec_env == "native":  # all training envs as rows of one batch, the base controller batched too
        from ffarm.environments.registered import make_vector_env
        from ffarm.learning.sb3 import FreeFloatingArmSB3VecEnv, ResidualSB3VecEnv

        # as gym.make_vec
        batch = make_vector_env(n_envs, autoreset_mode="same_step", **{**scenario.kwargs, **env_kwargs})
        kwargs = dict(chain)
        repeat = kwargs.get(ACTION_REPEAT, {}).get("repeat", 1)
        terms: Kwargs = reward_terms or {}  # keyword arguments (floats) of the wrappers
        venv: FreeFloatingArmSB3VecEnv
        if RESIDUAL_WRAPPER in kwargs:
            venv = ResidualSB3VecEnv(batch, repeat=repeat, **kwargs[RESIDUAL_WRAPPER], **terms)
        else:
            log_terms = {k: v for k, v in terms.items() if k.startswith("log_error")}
            venv = FreeFloatingArmSB3VecEnv(batch, repeat=repeat, **log_terms)
        return VecMonitor(venv, None if monitor_dir is None else str(monitor_dir / "native"))
    thunk = functools.partial(build_env, scenario, env_kwargs, chain, reward_terms)
    return make_vec_env(
        thunk,
        n_envs=n_envs,
        monitor_dir=None if monitor_dir is None else str(monitor_dir),
        vec_env_cls=SubprocVecEnv if vec_env == "subproc" else DummyVecEnv,
    )


def plan_vec(
    plan: Plan,
    env_kwargs: Kwargs,
    n_envs: int,
    monitor_dir: Path | None = None,
    vec_env: str = "dummy",
    reward_terms: dict[str, float] | None = None,
):
    """:func:`make_vec` with the plan's scenario and wrappers."""
    return make_vec(plan.scenario, env_kwargs, n_envs, policy_wrappers(plan), monitor_dir, vec_env, reward_terms)


def training_vec(plan: Plan, monitor_dir: Path | None = None):
    """The training ``VecEnv`` of ``plan``: :func:`plan_vec` of its training environments, inside SB3's
    ``VecNormalize`` (rewards only) with ``normalize_reward``. Training only: the policy never sees
    rewards, so the saved model needs no statistics to be scored. (Its running statistics are not
    checkpointed: a resumed run starts them afresh.)"""
    venv = plan_vec(
        plan,
        plan.train_env_kwargs,
        plan.n_envs,
        monitor_dir,
        plan.vec_env,
        plan.reward_terms if plan.config.residual or plan.vec_env == "native" else None,
    )
    if plan.normalize_reward:
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=plan.algo_kwargs.get("gamma", 0.99))
    return venv
