"""`python -m torchrl_safe.cli`: the `torchrl-safe` command."""

import sys

from . import main

sys.exit(main())
