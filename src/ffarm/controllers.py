"""Deprecated alias of :mod:`ffarm.control` (ffarm 0.1's flat layout); import from there instead."""

import warnings

from ffarm.control import *  # noqa: F403
from ffarm.control import __all__  # noqa: F401

warnings.warn("ffarm.controllers moved to ffarm.control; this alias will be removed in ffarm 0.5.0", DeprecationWarning, stacklevel=2)
