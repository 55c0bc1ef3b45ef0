"""``rgb_array`` frames of the spatial robot: MuJoCo's offscreen renderer, the target path drawn as small spheres.

Headless, MuJoCo needs an offscreen OpenGL backend: set ``MUJOCO_GL=egl`` (or ``osmesa``) before
importing mujoco. :mod:`ffarm.physics.spatial.plant` picks ``egl`` when neither ``MUJOCO_GL`` nor a
``DISPLAY`` is set.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ffarm.physics.spatial.plant import SpatialPlant

WIDTH, HEIGHT = 480, 360


class SpatialRenderer:
    """Frames of one plant's model, seen from a fixed camera looking at the arm's workspace."""

    def __init__(self, plant: SpatialPlant, width: int = WIDTH, height: int = HEIGHT) -> None:
        self.plant = plant
        self.renderer = mujoco.Renderer(plant.model, height, width)
        self.camera = mujoco.MjvCamera()
        self.camera.lookat[:] = (0.3, 0.0, 0.9)
        self.camera.distance, self.camera.azimuth, self.camera.elevation = 3.2, 135.0, -20.0

    def draw(self, qpos: np.ndarray, qvel: np.ndarray, path: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The robot at ``(qpos, qvel)``, the desired ``path`` (k, 3) in grey and the ``target`` in red."""
        self.plant.load(qpos, qvel)
        self.renderer.update_scene(self.plant.data, self.camera)
        scene = self.renderer.scene
        for point, size, rgba in [
            *((p, 0.01, (0.5, 0.5, 0.5, 1.0)) for p in path),
            (target, 0.025, (0.9, 0.1, 0.1, 1.0)),
        ]:
            if scene.ngeom >= scene.maxgeom:
                break
            mujoco.mjv_initGeom(
                scene.geoms[scene.ngeom],
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([size, 0.0, 0.0]),
                np.asarray(point, dtype=float),
                np.eye(3).ravel(),
                np.asarray(rgba, dtype=np.float32),
            )
            scene.ngeom += 1
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()
