"""The command line, ``qtree-planner`` (also ``python -m app.cli``).

``qtree-planner`` alone, or ``qtree-planner serve``, runs the service
(:func:`app.web.server.serve`); ``qtree-planner plan`` and ``qtree-planner
inspect`` are :mod:`app.cli.commands` (their arguments :mod:`app.cli.arguments`),
which plan in this process, as a planner process does, or on a service through
:mod:`planner_client`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from app.cli.arguments import add_commands
from app.settings import Settings
from app.web.server import serve


def _server_options(settings: Settings) -> argparse.ArgumentParser:
    options = argparse.ArgumentParser(add_help=False)
    options.add_argument(
        "--host", default=settings.host, help="bind address (default: %(default)s)"
    )
    options.add_argument(
        "--port", type=int, default=settings.port, help="TCP port (default: %(default)s)"
    )
    return options


def build_parser(settings: Settings) -> argparse.ArgumentParser:
    """The ``qtree-planner`` parser; the defaults come from the settings (``QTREE_*``)."""
    server_options = _server_options(settings)
    parser = argparse.ArgumentParser(
        prog="qtree-planner",
        description="Anytime path planning on quadtree abstractions. Without a command, serve.",
        parents=[server_options],
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")
    commands.add_parser(
        "serve", parents=[server_options], help="run the HTTP service (the default)"
    )
    add_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """Run the command the arguments name."""
    settings = Settings()
    args = build_parser(settings).parse_args(argv)
    if args.command not in (None, "serve"):
        # Imported only here: serving needs none of the commands' modules (0.3 s of imports).
        from app.cli.commands import run

        sys.exit(run(args))
    serve(args.host, args.port, settings)
