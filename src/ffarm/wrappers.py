"""Deprecated alias of :mod:`ffarm.environments.wrappers` (ffarm 0.1's flat layout); import from there instead."""

import warnings

from ffarm.environments.wrappers import *  # noqa: F403
from ffarm.environments.wrappers import __all__  # noqa: F401

warnings.warn("ffarm.wrappers moved to ffarm.environments.wrappers; this alias will be removed in ffarm 0.5.0", DeprecationWarning, stacklevel=2)
