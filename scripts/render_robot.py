"""Draw the README's picture of the robot: docs/robot.png (a frame a few seconds into an episode)."""

import sys
from pathlib import Path

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import ffarm  # noqa: F401  (registers the environments)


def main(out: str = "docs/robot.png") -> int:
    env = gym.make("FreeFloatingArm-v0", render_mode="rgb_array")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(150):
        env.step(np.clip(0.15 * rng.standard_normal(2) + [0.1, -0.05], -1, 1).astype(np.float32))
        env.render()  # accumulate the end-effector trace
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    plt.imsave(out, env.render())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
