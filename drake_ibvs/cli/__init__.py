"""The ``drake-ibvs`` command line (``drake_ibvs.entry`` runs it): ``main`` runs one command and
returns its exit status, ``make_parser`` builds its parser. What a user sees (the commands, the
exit statuses, the output folders) is ``drake-ibvs --help``: ``parser.DESCRIPTION``, in the
documentation's command-line reference.

- ``cli.session``: ``main``, one command from its arguments to its exit status, and the output
  folders it claimed;
- ``cli.exits``: the exit statuses, the exceptions that end a command on one line, and the line
  of each failure;
- ``cli.console``: results on stdout, progress and errors on stderr, printable in one line;
- ``cli.inputs``: the scenario (``--set``), the paths, the counts and the cost budget, checked
  before any work;
- ``cli.runs``: ``simulate``, ``compare``, ``linearize``, ``reproduce``;
- ``cli.sweep`` and ``cli.cluster``: ``sweep``, and its Dask cluster (``--scheduler``);
- ``cli.analyse``, ``cli.certify``: ``analyse``, ``certify``;
- ``cli.listing``: ``scenarios``, ``completion``;
- ``cli.parser``: ``make_parser``, every command's options.

Names with a leading underscore are shared between these modules, not API. The names imported
below are the package's API (the public names of the former ``cli`` module). Nothing heavy is
imported here: each command imports Drake, numpy or matplotlib when it runs, so ``--help`` and
``--version`` start in a fraction of a second.
"""

from drake_ibvs.cli.analyse import cmd_analyse as cmd_analyse
from drake_ibvs.cli.certify import CERTIFY_SECONDS_PER_BOX as CERTIFY_SECONDS_PER_BOX
from drake_ibvs.cli.certify import CERTIFY_TIME_BUDGET_S as CERTIFY_TIME_BUDGET_S
from drake_ibvs.cli.certify import cmd_certify as cmd_certify
from drake_ibvs.cli.cluster import SCHEDULER_TIMEOUT_S as SCHEDULER_TIMEOUT_S
from drake_ibvs.cli.exits import EXIT_INTERNAL_ERROR as EXIT_INTERNAL_ERROR
from drake_ibvs.cli.exits import EXIT_OK as EXIT_OK
from drake_ibvs.cli.exits import EXIT_STDOUT_CLOSED as EXIT_STDOUT_CLOSED
from drake_ibvs.cli.exits import EXIT_USAGE as EXIT_USAGE
from drake_ibvs.cli.exits import USER_ERRORS as USER_ERRORS
from drake_ibvs.cli.inputs import MEMORY_BUDGET_BYTES as MEMORY_BUDGET_BYTES
from drake_ibvs.cli.inputs import TIME_BUDGET_S as TIME_BUDGET_S
from drake_ibvs.cli.listing import cmd_completion as cmd_completion
from drake_ibvs.cli.listing import cmd_scenarios as cmd_scenarios
from drake_ibvs.cli.parser import FIGURE_FORMATS as FIGURE_FORMATS
from drake_ibvs.cli.parser import SLICE_NAMES as SLICE_NAMES
from drake_ibvs.cli.parser import make_parser as make_parser
from drake_ibvs.cli.runs import cmd_compare as cmd_compare
from drake_ibvs.cli.runs import cmd_linearize as cmd_linearize
from drake_ibvs.cli.runs import cmd_reproduce as cmd_reproduce
from drake_ibvs.cli.runs import cmd_simulate as cmd_simulate
from drake_ibvs.cli.session import main as main
from drake_ibvs.cli.sweep import cmd_sweep as cmd_sweep
from drake_ibvs.files import LOCK_FILE as LOCK_FILE
