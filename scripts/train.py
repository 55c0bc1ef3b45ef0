#!/usr/bin/env python
"""``python scripts/train.py ARGS`` = ``ffarm train ARGS``: train a residual (or scratch) RL policy with Stable-Baselines3."""

import sys

import ffarm.cli

if __name__ == "__main__":  # guarded: SubprocVecEnv workers may re-import this file
    sys.exit(ffarm.cli.main(["train", *sys.argv[1:]]))
