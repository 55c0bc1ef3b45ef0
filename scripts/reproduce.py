#!/usr/bin/env python
"""Reproduce the paper's Section 5: the same as ``ffarm reproduce`` (see ``--help``)."""

import sys

from ffarm.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
