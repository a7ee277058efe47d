"""What the command-line shims (`python -m train`, `python -m eval`) share: the help
formatter that shows every default, a parser whose errors are one line, negative values
joined to their flags, the usage error (exit code 2) and the --out check. Imports neither
jax nor mujoco, so `--help` stays fast."""

from __future__ import annotations

import argparse
import ast
import os
import re


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Every optional flag's default in --help ("(default: off)" for a switch); a flag
    whose default is None spells its default out in its help text."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("%(default)" in text or "(default:" in text or action.required or not action.option_strings
                or action.default is None or action.default is argparse.SUPPRESS):
            return text
        if action.nargs == 0 and action.default is False:
            return text + " (default: off)"
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage block
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


NEGATIVE_VALUE = re.compile(r"^-\.?\d")


def join_negative_values(argv):
    """["--forces", "-100:100:50"] -> ["--forces=-100:100:50"]: argparse reads a value that
    starts with '-' and is not a plain number (a grid, a vector) as a flag of its own."""
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            return out + list(argv[i:])
        if (tok.startswith("--") and "=" not in tok and i + 1 < len(argv)
                and NEGATIVE_VALUE.match(argv[i + 1])):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
        else:
            out.append(tok)
            i += 1
    return out


class UsageError(ValueError):
    """A bad flag value: one line on stderr, exit code 2."""


def key_value(flag: str, item: str):
    """One KEY=VALUE item of `flag` (--set, --action) -> (key, value): the key stripped, the
    value a Python literal (0.05, True, None, (1, 2)), else the bare string (a plan name)."""
    key, sep, text = item.partition("=")
    if not sep:
        raise UsageError(f"{flag} {item!r}: expected KEY=VALUE")
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        value = text
    return key.strip(), value


def check_out(path: str, is_file: bool = False) -> None:
    """--out is a folder (or a file with is_file), or can be created as one: no regular
    file (with is_file: no folder) in its place, none on its way."""
    if is_file and os.path.isdir(path):
        raise UsageError(f"--out {path!r} is an existing folder; give a file path")
    if not is_file and os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"--out {path!r} is an existing file, not a folder")
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise UsageError(f"--out {path!r}: {parent!r} is a file, not a folder")
