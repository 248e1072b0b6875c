"""cli/: the `mjx-standup` command line, parsing and printing only.

One module per command group (`verify`: check, repair; `sim`: scripted; `learn`:
statespace, learn; `monitor`: monitor, sweep, demo, plot), shared argument types
and the one-line error in `args`, the parser and entry point in `app`. The work is
done by the library (`mjx_standup.pipeline`, `verify`, `sim`); nothing outside
this package imports it.
"""

from mjx_standup.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
