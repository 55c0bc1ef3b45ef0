"""Deprecated alias of :mod:`ffarm.learning.sb3` (ffarm 0.1's flat layout); import from there instead."""

import warnings

from ffarm.learning.sb3 import *  # noqa: F403
from ffarm.learning.sb3 import __all__  # noqa: F401

warnings.warn("ffarm.sb3 moved to ffarm.learning.sb3; this alias will be removed in ffarm 0.5.0", DeprecationWarning, stacklevel=2)
