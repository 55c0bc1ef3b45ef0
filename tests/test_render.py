"""Rendering: ``rgb_array`` frames from numpy alone (Gymnasium's ``check_env`` passes without the
``render`` extra), ``human`` in the extra with a clear error without it."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import ffarm  # noqa: F401 - registers the ids
from ffarm.environments import render

PLAIN_INSTALL = "import sys; sys.modules['pygame'] = None\n"  # pygame-ce cannot be imported, as without the extra


def run_without_pygame(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", PLAIN_INSTALL + textwrap.dedent(code)], capture_output=True, text=True, timeout=120
    )


def test_check_env_with_its_render_checks_passes_without_pygame():
    out = run_without_pygame("""
        import warnings
        import gymnasium as gym
        import ffarm
        from gymnasium.utils.env_checker import check_env
        env = gym.make("FreeFloatingArm-v0")
        assert env.metadata["render_modes"] == ["rgb_array"], env.metadata
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*infinity.*")
            check_env(env.unwrapped)  # renders every listed mode
        frame = gym.make("FreeFloatingArm-v0", render_mode="rgb_array").unwrapped.render()
        print(frame.shape, frame.dtype, "pygame" in sys.modules and sys.modules["pygame"] is not None)
    """)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["(500,", "500,", "3)", "uint8", "False"]


def test_human_mode_without_pygame_names_the_extra():
    out = run_without_pygame("""
        import warnings
        import gymnasium as gym
        import ffarm
        from ffarm.environments.arm import FreeFloatingArmEnv
        try:
            FreeFloatingArmEnv(render_mode="human")
        except ImportError as err:
            print(err)
        # gym.make falls back on Gymnasium's HumanRendering over rgb_array, which needs pygame too
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make("FreeFloatingArm-v0", render_mode="human")
        try:
            env.reset(seed=0)
        except gym.error.DependencyNotInstalled as err:
            print(err)
    """)
    assert out.returncode == 0, out.stderr
    mine, gymnasiums = out.stdout.splitlines()
    assert 'pip install "ffarm[render]"' in mine and "rgb_array" in mine
    assert "pygame is not installed" in gymnasiums


def test_frame_shows_the_base_the_links_and_the_target():
    env = gym.make("FreeFloatingArm-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    base, target = env.unwrapped.state[:2], env.unwrapped.trajectory(0.0)[0]
    col, row = np.round(render._px(base)).astype(int)
    assert tuple(frame[row, col]) == (90, 90, 110)  # the base's centre of mass is inside its square
    col, row = np.round(render._px(target)).astype(int)
    ring = frame[row - 6 : row + 7, col - 6 : col + 7]
    assert np.any(np.all(ring == (30, 120, 220), axis=-1)) and tuple(frame[row, col]) != (30, 120, 220)  # a ring
    assert np.mean(np.all(frame == 255, axis=-1)) > 0.8  # mostly background


def test_polyline_and_shapes_clip_at_the_frame():
    canvas = render.Canvas()
    canvas.polyline(np.array([[-100.0, 250.0], [600.0, 250.0]]), (0, 0, 0))
    canvas.disc(np.array([-50.0, -50.0]), 10, (0, 0, 0))  # wholly outside: nothing drawn
    canvas.segment(np.array([490.0, 10.0]), np.array([520.0, 10.0]), 6, (1, 1, 1))
    assert np.all(canvas.frame[250] == 0) and np.all(canvas.frame[:5, :5] == 255)
    assert np.all(canvas.frame[10, 490:] == 1) and np.all(canvas.frame[20, 480:] == 255)


def test_human_mode_shows_the_frames_in_a_window(monkeypatch):
    pygame = pytest.importorskip("pygame", reason="human rendering needs the render extra (pygame-ce)")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gym.make("FreeFloatingArm-v0", render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    shown = pygame.surfarray.array3d(pygame.display.get_surface()).transpose(1, 0, 2)
    expected = gym.make("FreeFloatingArm-v0", render_mode="rgb_array")
    expected.reset(seed=0)
    expected.render()  # the human env rendered twice (at reset and above): its trace has two points
    assert np.array_equal(shown, expected.render())
    env.close()
