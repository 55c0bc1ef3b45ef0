#!/usr/bin/env python
"""Speed against peer environments; the same as ``ffarm bench`` (see ``ffarm.bench``)."""

import sys

from ffarm.bench import main

if __name__ == "__main__":
    sys.exit(main())
