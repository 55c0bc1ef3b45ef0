#!/usr/bin/env python
"""``python scripts/score.py ARGS`` = ``ffarm score ARGS``: evaluate policies and write a leaderboard."""

import sys

import ffarm.cli

if __name__ == "__main__":  # guarded: worker processes are spawned and re-import this file
    sys.exit(ffarm.cli.main(["score", *sys.argv[1:]]))
