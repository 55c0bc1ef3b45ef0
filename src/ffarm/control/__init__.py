"""Controllers: the policy protocol, the paper's DSC, computed torque, task-space baselines, the named baselines, Theorem 1.

Every controller sees only the observation and the nominal model (``env.unwrapped.nominal_model``)::

    from ffarm.control import make_baseline
    policy = make_baseline("dsc", env.unwrapped.nominal_model, n_envs=1, k1=3.0)
    action, _ = policy.predict(obs)

The spatial arm's controllers (``FreeFloatingArm3D-v0``, the ``spatial`` extra) are in
:mod:`ffarm.control.spatial`, not imported here: ``make_spatial_baseline("dsc", env)``.
"""

from ffarm.control.computed_torque import ComputedTorqueController, ComputedTorqueGains
from ffarm.control.dsc import DSCController, DSCGains, DSCOptions
from ffarm.control.observer import DSCObserverController, ObserverGains
from ffarm.control.policy import MissingObservation, Policy, ZeroPolicy
from ffarm.control.registry import (
    BASELINE_NAMES,
    CONTROLLER_KINDS,
    CONTROLLERS,
    BaselineConfig,
    ControllerKind,
    build_policy,
    configured_policy,
    load_baseline_config,
    make_baseline,
)
from ffarm.control.task_space import (
    ApproximateJacobianController,
    ApproximateJacobianGains,
    InverseJacobianController,
    InverseJacobianGains,
    TransposeJacobianController,
    TransposeJacobianGains,
)

__all__ = [
    "BASELINE_NAMES",
    "CONTROLLERS",
    "CONTROLLER_KINDS",
    "BaselineConfig",
    "ControllerKind",
    "ComputedTorqueController",
    "ComputedTorqueGains",
    "DSCController",
    "DSCGains",
    "DSCObserverController",
    "DSCOptions",
    "MissingObservation",
    "ObserverGains",
    "Policy",
    "ZeroPolicy",
    "build_policy",
    "configured_policy",
    "load_baseline_config",
    "make_baseline",
    "TransposeJacobianController",
    "TransposeJacobianGains",
    "ApproximateJacobianController",
    "ApproximateJacobianGains",
    "InverseJacobianController",
    "InverseJacobianGains",
]
