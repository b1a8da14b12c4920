"""``python -m drake_ibvs.cli``: the command line without the entry point's early signal handlers
(the documented entry points are ``drake-ibvs`` and ``python -m drake_ibvs``, through
``drake_ibvs.entry``)."""

import sys

from drake_ibvs.cli import main

if __name__ == "__main__":  # imported (the API pages import every module), it runs nothing
    sys.exit(main())
