"""``python -m drake_ibvs``: the ``drake-ibvs`` command line (``drake_ibvs.entry``)."""

import sys

from drake_ibvs.entry import main

sys.exit(main())
