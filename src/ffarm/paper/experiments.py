"""The closed-loop runs behind the paper's Figures 3-10, and running them.

Every run is one episode of :func:`ffarm.evaluation.rollout.rollout` (the episode loop that
scoring and training use too) on the Section 5 plant, model, trajectory and start:

* Fig. 3 / 4: ``dsc-no-nn`` / ``dsc``: x-y trajectory and x, y tracking errors without and
  with the neural compensators. The paper's simulation has no voltage limit, so Fig. 3 runs
  with the limit raised (:data:`UNCLIPPED_VOLTAGE`); ``dsc`` never reaches the default 250 V.
* Fig. 5: ``dsc`` with the voltage disturbance ``(1.5 e^{-2t}, 0.3 cos t)`` V.
* Fig. 6 / 7: voltages and torques, norms of ``W_i`` and ``eps_hat_i`` of the ``dsc`` run.
* Fig. 8: ``dsc`` with ``k1 = 0.5, 1, 3`` (``k2 = 3``), voltage limit raised so nothing clips.
* Fig. 9 / 10: ``p_pos`` and ``p_velo`` over successive windows, improved (``dsc``) versus
  conventional (``dsc-conventional``) DSC, over ``long_duration`` seconds. The same long
  ``dsc`` run checks Remark 4's numerics: ``eps(t)`` falls to ~3e-7 s by 120 s.

The errors are those of the true state (:class:`ffarm.evaluation.metrics.EpisodeSignals`); the
shipped paper scenarios have no observation noise, so they are also what the controller sees.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ffarm.control import DSCController, Policy, make_baseline
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.metrics import EpisodeSignals
from ffarm.evaluation.rollout import Episode, rollout

UNCLIPPED_VOLTAGE = 1.0e4  # V: a voltage limit no run reaches ("raise the limit so nothing clips")
K1_VALUES = (0.5, 1.0, 3.0)  # Figure 8 (k2 = 3 throughout)
# Observation keys kept per sample: the torques of Fig. 6, the velocities of Fig. 10 and the
# configuration g = (x0, y0, th0, q1, q2) (for the Jacobian check of the tests).
RECORDED = ("base_pose", "joint_pos", "torque", "ee_vel", "target_vel")


@dataclass(frozen=True)
class Experiment:
    """One closed-loop run: a shipped scenario, a named baseline, overrides and a duration (s).

    ``controller`` overrides the baseline's gains or options (e.g. ``{"k1": 3.0}``), ``env``
    the scenario's environment arguments (e.g. ``{"max_voltage": 1e4}``).
    """

    key: str
    label: str
    scenario: str
    baseline: str
    duration: float
    controller: dict[str, Any] = field(default_factory=dict)
    env: dict[str, Any] = field(default_factory=dict)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The environment arguments of the run: the scenario's spec, the duration, the overrides."""
        return {**load_scenario(self.scenario).kwargs, "duration": self.duration, **self.env}

    @property
    def steps(self) -> int:
        """Control periods in the run (for the progress bar)."""
        return int(round(self.duration / self.env_kwargs.get("dt", 0.01)))


def paper_experiments(duration: float = 30.0, long_duration: float = 120.0) -> dict[str, Experiment]:
    """The runs behind Figures 3-10, keyed by name; ``long_duration`` (s) for Figures 9-10."""
    if not (duration > 0 and long_duration > 0):
        raise ValueError(f"durations must be positive, got duration={duration!r}, long_duration={long_duration!r}")
    unclipped = {"max_voltage": UNCLIPPED_VOLTAGE}
    exps = [
        Experiment("no-nn", "DSC without neural compensators", "paper", "dsc-no-nn", duration, env=unclipped),
        Experiment("dsc", "improved DSC (with compensators)", "paper", "dsc", long_duration),
        # The exact case with Figure 5's disturbance (the ranked paper-disturbed draws a spread of plants).
        Experiment(
            "disturbed", "improved DSC, voltage disturbance", "paper", "dsc", duration, env={"disturbance": "paper"}
        ),
        Experiment("conventional", "conventional DSC (eps = 0.05 s)", "paper", "dsc-conventional", long_duration),
    ]
    exps += [
        Experiment(f"k1={k1:g}", f"k1 = {k1:g}, k2 = 3", "paper", "dsc", duration, {"k1": k1}, unclipped)
        for k1 in K1_VALUES
    ]
    return {e.key: e for e in exps}


@dataclass(frozen=True)
class ExperimentRun:
    """The episode of one :class:`Experiment`, with the arrays the figures and the report read.

    Sample arrays have ``N + 1`` rows (``t_k = k dt``, ``k = 0 .. N``), per-period arrays ``N``
    rows (period k acts over ``[t_k, t_k+1)``): see :class:`ffarm.evaluation.metrics.EpisodeSignals`.
    ``nonfinite_actions`` counts actions the controller had to replace (expected 0).
    """

    experiment: Experiment
    episode: Episode
    nonfinite_actions: int

    @property
    def signals(self) -> EpisodeSignals:
        return self.episode.signals

    @property
    def t(self) -> np.ndarray:
        """Sample times ``t_k = k dt`` (s), ``(N + 1,)``."""
        return self.episode.time

    @property
    def x(self) -> np.ndarray:
        """End-effector position (m), ``(N + 1, 2)``."""
        return self.episode.ee_pos

    @property
    def xd(self) -> np.ndarray:
        """Desired position (m), ``(N + 1, 2)``."""
        return self.episode.target_pos

    @property
    def error(self) -> np.ndarray:
        """``x - x_d`` (m), ``(N + 1, 2)``."""
        return self.x - self.xd

    @property
    def error_norm(self) -> np.ndarray:
        """``||x - x_d||`` (m), ``(N + 1,)``."""
        return self.signals.position_error

    @property
    def velocity_error_norm(self) -> np.ndarray:
        """``||dx - dx_d||`` (m/s), ``(N + 1,)``."""
        return self.signals.velocity_error

    @property
    def g(self) -> np.ndarray:
        """Measured configuration ``(x0, y0, th0, q1, q2)`` (m, m, rad, rad, rad), ``(N + 1, 5)``."""
        return np.hstack([self.episode.observed["base_pose"], self.episode.observed["joint_pos"]])

    @property
    def torque(self) -> np.ndarray:
        """Motor torques (N m), ``(N + 1, 2)``."""
        return self.episode.observed["torque"]

    @property
    def voltage(self) -> np.ndarray:
        """Applied voltages (V, without the disturbance), ``(N, 2)``."""
        return self.signals.voltage

    @property
    def w_norms(self) -> np.ndarray:
        """DSC runs: ``||W_i||_F`` after each period's update, ``(N, 3)``."""
        return self.episode.probed["w_norms"]

    @property
    def eps_hat_norms(self) -> np.ndarray:
        """DSC runs: ``||eps_hat_i||`` after each period's update, ``(N, 3)``."""
        return self.episode.probed["eps_hat_norms"]

    @property
    def eps(self) -> np.ndarray:
        """DSC runs: the filter gains ``eps_2, eps_3`` (s) of each period, ``(N, 2)``."""
        return self.episode.probed["eps"]

    @property
    def clipped(self) -> bool:
        """Whether any applied voltage sat at the limit."""
        return bool(np.any(self.signals.saturated))

    @property
    def termination_reason(self) -> str | None:
        return self.signals.termination_reason

    def prefix(self, duration: float) -> ExperimentRun:
        """The first ``duration`` seconds of this run (the runs are deterministic, so a run's
        prefix is the shorter run)."""
        s, ep = self.signals, self.episode
        n = int(round(duration / s.dt))
        if n > s.steps:
            raise ValueError(f"the run lasts {s.duration:g} s, shorter than the requested duration {duration:g} s")
        samples, periods = slice(0, n + 1), slice(0, n)
        ended = n == s.steps  # the prefix keeps a termination only if it ends where the run did
        signals = dataclasses.replace(
            s,
            position_error=s.position_error[samples],
            velocity_error=s.velocity_error[samples],
            voltage=s.voltage[periods],
            saturated=s.saturated[periods],
            rewards=s.rewards[periods],
            failed=s.failed and ended,
            termination_reason=s.termination_reason if ended else None,
            horizon_steps=n,
        )
        episode = dataclasses.replace(
            ep,
            signals=signals,
            observed={k: v[samples] for k, v in ep.observed.items()},
            probed={k: v[periods] for k, v in ep.probed.items()},
            ee_pos=ep.ee_pos[samples],
            target_pos=ep.target_pos[samples],
        )
        return ExperimentRun(self.experiment, episode, self.nonfinite_actions)


def dsc_run(runs: dict[str, ExperimentRun], duration: float) -> ExperimentRun:
    """The improved DSC over its first ``duration`` seconds (Figures 4-8): a prefix of the long run."""
    return runs["dsc"].prefix(min(duration, runs["dsc"].signals.duration))


def _dsc_internals(policy: Policy) -> dict[str, np.ndarray]:
    """What Figure 7 and Remark 4 plot of a DSC run, after each period's update."""
    if not isinstance(policy, DSCController):
        return {}
    return {"w_norms": policy.w_norms[0], "eps_hat_norms": policy.eps_hat_norms[0], "eps": policy.eps[0]}


def run_experiment(exp: Experiment) -> ExperimentRun:
    """Simulate ``exp`` once, from seed 0 (the paper scenarios are deterministic)."""
    policies: list[Policy] = []

    def build(env: Any) -> tuple[Policy, Any]:
        policies.append(make_baseline(exp.baseline, env.unwrapped.nominal_model, **exp.controller))
        return policies[-1], env

    episode = rollout(build, exp.env_kwargs, seed=0, record=RECORDED, probe=_dsc_internals)
    return ExperimentRun(exp, episode, policies[0].nonfinite_actions)
