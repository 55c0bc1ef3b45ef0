#!/usr/bin/env python
"""Speed against peer environments; the same as ``ffarm bench`` (see ``ffarm.speed.bench``)."""

import sys

from ffarm.speed.bench import main

if __name__ == "__main__":
    sys.exit(main())
