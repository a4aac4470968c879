"""What every `testbed` command line shares: help that shows defaults and examples, and
`--version`."""

from __future__ import annotations

import argparse
import sys

from sim.outputs.outdir import tool_version


class HelpFormatter(argparse.HelpFormatter):
    """Help with each option's default appended (when it has one worth saying and its text
    does not already say it); an "examples:" epilog kept line by line as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith(EXAMPLES):
            return "\n".join(indent + ln for ln in text.splitlines())
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if ("default" in text.lower() or d is None or d is False or d is argparse.SUPPRESS
                or d == []):
            return text
        if action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
            return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"
        return text


#: The first line of an examples epilog.
EXAMPLES = "examples:"


def examples(*lines: str) -> str:
    """An epilog of example command lines (kept as written by `HelpFormatter`)."""
    return EXAMPLES + "\n" + "\n".join(f"  {ln}" for ln in lines)


def version_text(prog: str = "testbed") -> str:
    """`testbed 0.1.0 (Python 3.x)`."""
    v = sys.version_info
    return f"{prog} {tool_version()} (Python {v.major}.{v.minor}.{v.micro})"


def add_version(p: argparse.ArgumentParser, prog: str = "testbed") -> None:
    p.add_argument("--version", action="version", version=version_text(prog),
                   help="print the version and exit")
