"""`python -m train.cli ...` runs the `fmplan` command line."""

import sys

from train.cli import main

sys.exit(main())
