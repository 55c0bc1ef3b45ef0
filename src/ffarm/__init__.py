"""ffarm: a benchmark for controlling a free-floating space manipulator with DC-motor joints.

Importing ffarm registers ``FreeFloatingArm-v0`` and the other scenarios of ``envs/``, and the spatial
``FreeFloatingArm3D-v0`` (which needs the ``spatial`` extra to be made).
``TERMINATION_REASONS[info["termination_code"]]`` is why an episode terminated (None: it did not).
"""

from importlib.metadata import PackageNotFoundError, version

from ffarm.environments.registration import register_all, register_spatial
from ffarm.physics.layout import REASONS as TERMINATION_REASONS

try:
    __version__ = version("ffarm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

register_all()
register_spatial()

__all__ = ["TERMINATION_REASONS", "__version__"]
