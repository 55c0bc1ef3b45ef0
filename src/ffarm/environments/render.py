"""Drawing the robot: frames rasterised with numpy (``rgb_array`` needs nothing more), shown in a
pygame window for ``human`` (the ``render`` extra: ``pip install "ffarm[render]"``).

The frame is small (a few shapes and two polylines on 500 x 500 pixels), so a rasteriser of
filled discs, rings, thick segments, a convex polygon and one-pixel polylines is all it takes:
each shape fills the pixels of its bounding box whose centres it covers.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence

import numpy as np

SIZE = 500  # px, square frame
SCALE = 150.0  # px per m
ORIGIN = (SIZE / 2, SIZE * 0.75)  # where the inertial origin is drawn (px)
HUMAN_NEEDS = 'render_mode="human" needs pygame-ce, which the render extra installs: pip install "ffarm[render]" (render_mode="rgb_array" needs nothing more)'


def pygame_installed() -> bool:
    """Whether ``human`` rendering can open a window (pygame-ce importable)."""
    return importlib.util.find_spec("pygame") is not None


def _px(point: np.ndarray | Sequence[tuple[float, float]]) -> np.ndarray:
    """Pixel coordinates (column, row) of points in metres, ``(..., 2)``."""
    point = np.asarray(point, dtype=float)
    return np.stack([ORIGIN[0] + SCALE * point[..., 0], ORIGIN[1] - SCALE * point[..., 1]], axis=-1)


class Canvas:
    """An RGB frame ``(SIZE, SIZE, 3)`` of ``uint8`` and the shapes drawn on it, in pixel coordinates."""

    def __init__(self) -> None:
        self.frame = np.full((SIZE, SIZE, 3), 255, dtype=np.uint8)

    def _fill(self, corners: np.ndarray, inside, color: tuple[int, int, int]) -> None:
        """Colour the pixels within the bounding box of ``corners`` where ``inside(x, y)`` holds."""
        (x0, y0), (x1, y1) = np.floor(corners.min(axis=0)), np.ceil(corners.max(axis=0))
        x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), SIZE - 1), min(int(y1), SIZE - 1)
        if x0 > x1 or y0 > y1:
            return  # outside the frame
        y, x = np.mgrid[y0 : y1 + 1, x0 : x1 + 1].astype(float)
        self.frame[y0 : y1 + 1, x0 : x1 + 1][inside(x, y)] = color

    def disc(self, centre: np.ndarray, radius: float, color: tuple[int, int, int], width: float = 0.0) -> None:
        """A filled disc, or with ``width`` a ring of that thickness (px)."""
        cx, cy = centre
        inner = (radius - width) ** 2 if width else -1.0

        def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            d2 = (x - cx) ** 2 + (y - cy) ** 2
            return (inner <= d2) & (d2 <= radius**2)

        self._fill(np.array([[cx - radius, cy - radius], [cx + radius, cy + radius]]), inside, color)

    def segment(self, a: np.ndarray, b: np.ndarray, width: float, color: tuple[int, int, int]) -> None:
        """A segment of ``width`` px from ``a`` to ``b`` (pixels within ``width / 2`` of it)."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        d = b - a
        length2 = max(float(d @ d), 1e-12)

        def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            t = np.clip(((x - a[0]) * d[0] + (y - a[1]) * d[1]) / length2, 0.0, 1.0)
            return (x - a[0] - t * d[0]) ** 2 + (y - a[1] - t * d[1]) ** 2 <= (width / 2) ** 2

        self._fill(np.array([a - width, b + width, a + width, b - width]), inside, color)

    def polygon(self, corners: np.ndarray, color: tuple[int, int, int]) -> None:
        """A filled convex polygon (corners in order, either way round)."""
        edges = np.roll(corners, -1, axis=0) - corners

        def inside(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            cross = np.stack([e[0] * (y - c[1]) - e[1] * (x - c[0]) for c, e in zip(corners, edges)])
            return np.all(cross >= 0, axis=0) | np.all(cross <= 0, axis=0)

        self._fill(corners, inside, color)

    def polyline(self, points: np.ndarray, color: tuple[int, int, int]) -> None:
        """A one-pixel line through ``points`` ``(n, 2)``: each segment sampled every half pixel."""
        if len(points) < 2:
            return
        steps = np.diff(points, axis=0)
        n = np.maximum(np.ceil(2 * np.abs(steps).max(axis=1)), 1).astype(np.int64)  # samples per segment
        which = np.repeat(np.arange(len(steps)), n)
        t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
        samples = np.round(np.vstack([points[which] + steps[which] * t[:, None], points[-1:]])).astype(np.int64)
        keep = np.all((samples >= 0) & (samples < SIZE), axis=1)
        self.frame[samples[keep, 1], samples[keep, 0]] = color


def draw_frame(base_pose, base_size, joints, trace, desired, target) -> np.ndarray:
    """The frame of one state: the base as a square at its attitude, links and joints, the
    end-effector trace, the desired path and the current target point."""
    canvas = Canvas()
    canvas.polyline(_px(desired), (120, 170, 230))
    if len(trace) > 1:
        canvas.polyline(_px(np.asarray(trace)), (230, 120, 60))
    # Base: a square of side 2 b0 centred on its centre of mass, turned by th0.
    x0, y0, th0 = base_pose
    c, s = math.cos(th0), math.sin(th0)
    corners = [
        (x0 + base_size * (c * u - s * v), y0 + base_size * (s * u + c * v))
        for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]
    canvas.polygon(_px(corners), (90, 90, 110))
    chain = _px(np.asarray(joints[:3]))
    for a, b in zip(chain[:-1], chain[1:]):
        canvas.segment(a, b, 6, (40, 40, 40))
    for joint in chain[:2]:
        canvas.disc(joint, 7, (200, 60, 60))
    canvas.disc(chain[2], 5, (30, 30, 30))
    canvas.disc(_px(target), 6, (30, 120, 220), width=2)
    return canvas.frame


class Renderer:
    """Draws frames (:func:`draw_frame`); in ``human`` mode shows them in a pygame window at ``fps``."""

    def __init__(self, render_mode: str, fps: int) -> None:
        self.render_mode = render_mode
        self.fps = fps
        self.window = None
        if render_mode == "human":
            try:
                import pygame
            except ImportError as err:
                raise ImportError(HUMAN_NEEDS) from err
            self.pygame = pygame
            pygame.display.init()  # display only: no audio device is needed
            self.window = pygame.display.set_mode((SIZE, SIZE))
            self.clock = pygame.time.Clock()

    def draw(self, **state) -> np.ndarray | None:
        frame = draw_frame(**state)
        if self.window is None:
            return frame
        self.pygame.surfarray.blit_array(self.window, frame.transpose(1, 0, 2))
        self.pygame.event.pump()
        self.pygame.display.flip()
        self.clock.tick(self.fps)
        return None

    def close(self) -> None:
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None
