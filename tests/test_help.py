"""Every command's --help as a new user reads it (issue 20, item 5).

Rendered through Rich as on a terminal: the [unit] notes survive, flags show no <bool>, float
defaults are readable, --robot has one default everywhere and --out always states its default.
"""

from __future__ import annotations

import re

import pytest
import typer
from typer.testing import CliRunner

from rx90.cli import DEFAULT_ROBOT, app

runner = CliRunner()
WIDE = {"COLUMNS": "250", "TERMINAL_WIDTH": "250"}


def _commands():
    """(argv prefix, command) for the app, every group and every command."""

    def walk(command, prefix):
        yield prefix, command
        for name, sub in getattr(command, "commands", {}).items():
            yield from walk(sub, prefix + [name])

    return list(walk(typer.main.get_command(app), []))


COMMANDS = _commands()
LEAVES = [(p, c) for p, c in COMMANDS if not hasattr(c, "commands")]


def _flat(text: str) -> str:
    """Help text without box drawing and with whitespace collapsed (wrapping cannot split a check)."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())


def _raw(text: str | None) -> str:
    """A help string as written in rx90/cli.py (undo the markup escape)."""
    return (text or "").replace("\\[", "[")


def _help(prefix):
    result = runner.invoke(app, prefix + ["--help"], env=WIDE)
    assert result.exit_code == 0, result.output
    return _flat(result.stdout)


@pytest.fixture(scope="module")
def rendered():
    return {" ".join(prefix): _help(prefix) for prefix, _ in COMMANDS}


def test_all_commands_are_covered():
    names = {" ".join(p) for p, _ in LEAVES}
    assert {"fit-friction", "identify", "validate", "simulate", "excite", "preprocess", "fit-flexibility", "diagnose",
            "config check", "artefacts show", "measure stribeck", "measure excitation", "measure seam", "measure tap"} <= names


def test_bracketed_units_survive_rich_markup(rendered):
    """Every [...] written in a help text (units like [mm/s], [rad/s], [m]) is shown as written."""
    checked = 0
    for prefix, command in COMMANDS:
        text = rendered[" ".join(prefix)]
        for source in [command.help] + [getattr(p, "help", None) for p in command.params]:
            for token in re.findall(r"\[[^\]\[]+\]", _raw(source)):
                assert token in text, (prefix, token)
                checked += 1
    assert checked >= 10  # the [mm/s], [mm], [m], [rad/s], [Hz] ... notes exist, so the check bites


def test_no_type_placeholder_on_flags_and_no_raw_float_defaults(rendered):
    for name, text in rendered.items():
        assert "<bool>" not in text, name
        assert "list[" not in text, name
        assert not re.search(r"\d\.\d{7,}", text), (name, re.search(r"\d\.\d{7,}", text))
    assert "[default: (pi/4 = 0.7854)]" in rendered["excite"]


def test_robot_has_one_default_everywhere(rendered):
    with_robot = [(p, c) for p, c in LEAVES if any("--robot" in q.opts for q in c.params)]
    assert len(with_robot) >= 12
    for prefix, command in with_robot:
        option = next(q for q in command.params if "--robot" in q.opts)
        text = rendered[" ".join(prefix)]
        assert not option.required, prefix
        if prefix == ["fit-friction"]:  # only the friction model kinds come from it: its own stated default
            assert option.default is None and "[default: (none: gear models" in text
            continue
        assert option.default == DEFAULT_ROBOT, prefix
        assert f"[default: {DEFAULT_ROBOT.as_posix()}]" in text, prefix


def test_out_states_its_default(rendered):
    for prefix, command in LEAVES:
        option = next((q for q in command.params if "--out" in q.opts), None)
        assert option is not None, f"{prefix} has no --out"
        text = rendered[" ".join(prefix)]
        row = text[text.index("--out "):]
        shown = option.show_default if isinstance(option.show_default, str) else option.default
        assert shown is not None, prefix
        assert re.match(r"--out <path> .*?\[default: \(?" + re.escape(str(shown)), row), (prefix, row[:200])
