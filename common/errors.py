"""`UserError`: the family of errors a user's input causes, which `bottlefarm` reports in one line.

`bottlefarm.cli.main` catches every `UserError`, prints `bottlefarm <command>: error: <message>`
to stderr (the message says what was wrong and what to do) and returns exit status 2, with no
traceback; `bottlefarm --debug ...` or `BOTTLEFARM_DEBUG=1` re-raises it to show one. Any other
exception is a bug and keeps its traceback. Each module's own error (`SweepConfigError`,
`ResumeError`, `CheckpointError`, ...) subclasses `UserError` and the built-in it extends, so
callers that catch `ValueError` still do. This module imports nothing.
"""

from __future__ import annotations

import os

DEBUG_ENV = "BOTTLEFARM_DEBUG"


class UserError(Exception):
    """An input the command cannot use; the message names it and what to do instead."""


def debug_enabled() -> bool:
    """True when `BOTTLEFARM_DEBUG` is set to something other than '', '0', 'false', 'no' or 'off'."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no", "off")


def format_error(command: str, exc: BaseException) -> str:
    """The one line `bottlefarm` prints for a refused input: `bottlefarm <command>: error: <message>`
    (a message of several lines, e.g. one quoting a library's error, joined with '; ')."""
    prog = f"bottlefarm {command}".strip()
    message = "; ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    return f"{prog}: error: {message}"


def check_at_least(checks: dict[str, tuple[float | None, float, str]]) -> None:
    """`{option: (value, least, what it counts)}`: a `UserError` for the first value below its least,
    e.g. `--jobs 0: must be at least 1 (worker processes)`; a None value (the default) passes."""
    for option, (value, least, what) in checks.items():
        if value is not None and value < least:
            raise UserError(f"{option} {value}: must be at least {least} ({what})")


def describe_yaml_error(exc: Exception, text: str) -> str:
    """'not valid YAML at line L, column C: <problem>' of a PyYAML error raised on `text` (PyYAML's
    own message names the stream `<unicode string>`, not the file, over several lines)."""
    mark = getattr(exc, "problem_mark", None)
    where = "" if mark is None else f" at line {mark.line + 1}, column {mark.column + 1}"
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    hint = " (YAML indents with spaces, never tabs)" if "\t" in text else ""
    return f"not valid YAML{where}: {problem}{hint}"
