"""``python -m ffarm``: the ``ffarm`` command (:mod:`ffarm.cli`)."""

import sys

from ffarm.cli import main

sys.exit(main())
