"""``python -m drake_ibvs``: the ``drake-ibvs`` command line."""

import sys

from drake_ibvs.cli import main

sys.exit(main())
