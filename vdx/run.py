"""`python -m vdx.run`: the command line of vdx (vdx/cli.py, whose docstring is the --help
text); the training loop is vdx/loop.py, the console output vdx/console.py, the pre-compile
checks vdx/checks.py."""

import sys

from vdx.cli import main

if __name__ == "__main__":
    sys.exit(main())
