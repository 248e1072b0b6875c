"""`python -m mjx_standup.cli`: the same entry point as the `mjx-standup` script."""

import sys

from mjx_standup.cli.app import main

sys.exit(main())
