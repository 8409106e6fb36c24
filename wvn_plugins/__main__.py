"""`python -m wvn_plugins ...`: the `wvn` command line, for where the console script is not on PATH."""

import sys

from .cli import main

sys.exit(main(prog="python -m wvn_plugins"))
