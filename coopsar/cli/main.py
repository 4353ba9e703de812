"""Entry point of the ``coopsar`` command.

Each package contributes its subcommands from a ``cli`` module with a
``register(cli: CommandLine) -> None`` function. Registration must stay light: handlers
import torch, open3d or fastapi inside themselves, so ``coopsar --help`` starts fast.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Callable, Sequence

#: Modules that contribute subcommands, in help order. A module that is not installed is
#: skipped (only absence is tolerated; an import error in a present module is raised).
PLUGINS: tuple[str, ...] = (
    "coopsar.cli.scenario",
    "sim.cli",
    "agents.altitude.cli",
    "agents.guidance.training.cli",
    "gcs.allocation.training.cli",
    "gcs.mapping.cli",
    "gcs.search.cli",
    "gcs.mission.cli",
    "gcs.recording.cli",
    "web.cli",
    "agents.cli",
    "coopsar.demo.cli",
    "coopsar.cli.bench",
)

#: Command groups shared by several packages (``coopsar bench sim``, ``coopsar bench map``...).
GROUPS: dict[str, str] = {
    "scenario": "validate, inspect and generate scenario files",
    "sim": "simulator processes",
    "train": "train learned models",
    "eval": "evaluate models and filters against ground truth",
    "bench": "benchmarks that print a table (or JSON with --json)",
    "map": "point-cloud map merging and evaluation",
    "log": "mission logs and recordings",
}

Handler = Callable[[argparse.Namespace], int | None]


class CommandLine:
    """The parser tree that plugins add to."""

    def __init__(self) -> None:
        self.parser = argparse.ArgumentParser(
            prog="coopsar",
            description="Cooperative UAV search and rescue: GCS, onboard agents and simulator.",
        )
        self._top = self.parser.add_subparsers(dest="command", metavar="COMMAND")
        self._groups: dict[str, argparse._SubParsersAction] = {}

    def command(self, name: str, help: str, handler: Handler) -> argparse.ArgumentParser:
        """Add a top-level command (``coopsar serve``)."""
        p = self._top.add_parser(name, help=help, description=help)
        p.set_defaults(func=handler)
        return p

    def subcommand(self, group: str, name: str, help: str, handler: Handler) -> argparse.ArgumentParser:
        """Add ``coopsar GROUP NAME`` (for example ``coopsar bench sim``)."""
        if group not in self._groups:
            gp = self._top.add_parser(group, help=GROUPS.get(group, group), description=GROUPS.get(group))
            gp.set_defaults(func=lambda _a, gp=gp: (gp.print_help(), 2)[1])
            self._groups[group] = gp.add_subparsers(dest=f"{group}_command", metavar="SUBCOMMAND")
        p = self._groups[group].add_parser(name, help=help, description=help)
        p.set_defaults(func=handler)
        return p


def build() -> CommandLine:
    cli = CommandLine()
    for name in PLUGINS:
        try:
            present = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            present = False
        if present:
            importlib.import_module(name).register(cli)
    return cli


def main(argv: Sequence[str] | None = None) -> int:
    cli = build()
    args = cli.parser.parse_args(argv)
    if not getattr(args, "func", None):
        cli.parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
