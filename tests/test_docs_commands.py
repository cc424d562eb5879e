"""docs/commands.md against the real parser: every option of every `nes` command, with its default.

The parser is pipeline.cli.main.build_parser(), walked through every sub-command (nested ones such as
`nes study launch` included).  Each command that takes options has a section in docs/commands.md headed by
the command in backticks (``### `nes study launch` ``); in it, every option string must appear, and every
positional argument's metavar (each alternative of ``STUDY.toml|NAME``).  Every option has a list item of
its own that starts with it ("- `--opt VALUE`: ..."); its default, unless it is None, argparse.SUPPRESS or
empty (nothing to state), must follow the word "default" there ("(default: X)").  Flags that take no value
(store_true and the like) have no default to state: they are off unless given.  An option with choices
must list each of them in its item.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from pipeline.cli.main import build_parser

DOC = Path(__file__).resolve().parents[1] / "docs" / "commands.md"


def commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("nes",)):
    """(path, parser) of every command and sub-command, depth first."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, (*path, name))


def documented_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [
        a
        for a in parser._actions
        if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)) and a.help != argparse.SUPPRESS
    ]


COMMANDS = [(" ".join(path), parser) for path, parser in commands(build_parser()) if documented_actions(parser)]


def sections(text: str) -> dict[str, str]:
    """The text under each heading that names a command in backticks, up to the next heading of its level or
    above."""
    headings = list(re.finditer(r"^(#+)\s+`(nes(?: [\w-]+)*)`\s*$", text, flags=re.M))
    out = {}
    for m in headings:
        level = len(m.group(1))
        end = re.compile(rf"^#{{1,{level}}}\s", flags=re.M).search(text, m.end())
        out[m.group(2)] = text[m.end() : end.start() if end else len(text)]
    return out


def mentions(text: str, word: str) -> bool:
    """``word`` in ``text`` as a whole token (``--n`` is not in ``--n-trials``, ``1`` is not in ``1.5``)."""
    return re.search(rf"(?<![\w.-]){re.escape(word)}(?![\w-]|\.\w)", text) is not None


def item(section: str, option: str) -> str:
    """The list item that documents ``option``: it starts with the option in backticks."""
    items = re.split(r"^- ", section, flags=re.M)[1:]
    for text in items:
        first = re.match(r"`([^`]*)`", text)
        if first and option in first.group(1).split():
            return text
    return ""


def spellings(default) -> set[str]:
    """How a default may be written: as argparse prints it, and a whole float without its ``.0``."""
    out = {str(default)}
    if isinstance(default, float) and default.is_integer():
        out.add(f"{default:g}")
    return out


def has_default(action: argparse.Action) -> bool:
    if action.nargs == 0:  # a flag: store_true, store_false, store_const, count
        return False
    return action.default not in (None, argparse.SUPPRESS) and action.default not in ([], (), "")


@pytest.fixture(scope="module")
def doc() -> dict[str, str]:
    return sections(DOC.read_text(encoding="utf-8"))


def test_the_parser_has_commands_to_check():
    names = [name for name, _ in COMMANDS]
    assert "nes study launch" in names and "nes compile" in names and len(names) >= 15, names


@pytest.mark.parametrize("name, parser", COMMANDS, ids=[name for name, _ in COMMANDS])
def test_every_option_and_default_is_documented(doc, name, parser):
    assert name in doc, f"docs/commands.md has no section headed `{name}`"
    section = doc[name]
    missing = []
    for action in documented_actions(parser):
        if not action.option_strings:  # a positional argument: its metavar (each of A|B)
            metavar = action.metavar or action.dest
            missing += [f"positional {m}" for m in metavar.split("|") if not mentions(section, m)]
            continue
        for option in action.option_strings:
            if not mentions(section, f"`{option}") and not mentions(section, option):
                missing.append(option)
        text = item(section, action.option_strings[0])
        if not text:
            missing.append(f"{action.option_strings[0]}: no list item starting with it")
            continue
        if has_default(action):
            stated = re.findall(r"\bdefault\b([^)]*)", text)  # what follows "default", up to its bracket
            if not any(mentions(part, s) for part in stated for s in spellings(action.default)):
                missing.append(f"{action.option_strings[0]}: default {action.default!r}")
        for choice in action.choices or ():
            if not mentions(text, str(choice)):
                missing.append(f"{action.option_strings[0]}: choice {choice!r}")
    assert not missing, f"{name} in docs/commands.md lacks: {', '.join(missing)}"


def test_no_section_for_a_command_that_does_not_exist(doc):
    assert not set(doc) - {name for name, _ in COMMANDS}, set(doc) - {name for name, _ in COMMANDS}
