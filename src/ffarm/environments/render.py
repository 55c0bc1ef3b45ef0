"""Drawing the robot with pygame (as Gymnasium's classic-control environments do)."""

from __future__ import annotations

import math

import numpy as np

SIZE = 500  # px, square frame
SCALE = 150.0  # px per m
ORIGIN = (SIZE / 2, SIZE * 0.75)  # where the inertial origin is drawn (px)


def _px(point: np.ndarray) -> tuple[float, float]:
    return (ORIGIN[0] + SCALE * float(point[0]), ORIGIN[1] - SCALE * float(point[1]))


class Renderer:
    """Draws frames: the base as a square at its attitude, links and joints, the end-effector
    trace, the desired path and the current target point."""

    def __init__(self, render_mode: str, fps: int) -> None:
        try:
            import pygame
        except ImportError as err:  # pragma: no cover - depends on the extra
            raise ImportError('rendering needs pygame-ce: pip install "ffarm[render]"') from err
        self.pygame = pygame
        self.render_mode = render_mode
        self.fps = fps
        self.window = None
        self.clock = None
        if render_mode == "human":
            pygame.display.init()  # display only: no audio device is needed
            self.window = pygame.display.set_mode((SIZE, SIZE))
            self.clock = pygame.time.Clock()

    def draw(self, base_pose, base_size, joints, trace, desired, target):
        pygame = self.pygame
        surf = pygame.Surface((SIZE, SIZE))
        surf.fill((255, 255, 255))
        pygame.draw.aalines(surf, (120, 170, 230), False, [_px(p) for p in desired])
        if len(trace) > 1:
            pygame.draw.aalines(surf, (230, 120, 60), False, [_px(p) for p in trace])
        # Base: a square of side 2 b0 centred on its centre of mass, turned by th0.
        x0, y0, th0 = base_pose
        c, s = math.cos(th0), math.sin(th0)
        corners = [(x0 + base_size * (c * u - s * v), y0 + base_size * (s * u + c * v))
                   for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        pygame.draw.polygon(surf, (90, 90, 110), [_px(p) for p in corners])
        chain = [joints[0], joints[1], joints[2]]
        for a, b in zip(chain[:-1], chain[1:]):
            pygame.draw.line(surf, (40, 40, 40), _px(a), _px(b), 6)
        for joint in chain[:2]:
            pygame.draw.circle(surf, (200, 60, 60), _px(joint), 7)
        pygame.draw.circle(surf, (30, 30, 30), _px(chain[2]), 5)
        pygame.draw.circle(surf, (30, 120, 220), _px(target), 6, 2)
        if self.render_mode == "human":
            self.window.blit(surf, (0, 0))
            pygame.event.pump()
            pygame.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(np.array(pygame.surfarray.pixels3d(surf)), axes=(1, 0, 2)).copy()

    def close(self) -> None:
        if self.window is not None:
            self.pygame.display.quit()
            self.window = None
