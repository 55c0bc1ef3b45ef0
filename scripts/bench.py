#!/usr/bin/env python
"""Speed against peer environments; the same as ``ffarm bench`` (see ``ffarm.cli.bench``)."""

import sys

from ffarm.cli.bench import main

if __name__ == "__main__":
    sys.exit(main())
