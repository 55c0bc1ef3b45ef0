"""Policies: where a policy argument (a baseline's name, a ``policy.toml``, an SB3 file,
``module:attribute``) is resolved to a controller or a learned policy, with its wrappers.

* :mod:`~ffarm.policies.sources`: policy sources, ``policy.toml`` files, their wrappers;
* :mod:`~ffarm.policies.sb3_files`: SB3 model files, loaded as plain policies.
"""

from ffarm.policies.sources import (
    PolicyFile,
    PolicySource,
    apply_wrappers,
    load_policy_file,
    resolve_policies,
    resolve_policy,
)

__all__ = ["PolicyFile", "PolicySource", "apply_wrappers", "load_policy_file", "resolve_policies", "resolve_policy"]
