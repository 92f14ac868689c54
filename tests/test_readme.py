"""Every shell command in README.md runs as written: each ``ros2-pilco`` command line parses
with the real argument parser (options, choices, values), its ``--help`` runs, and every
script, executable and file it names exists."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from ros2_pilco.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_BYTES = 10 * 1024


def shell_lines() -> list[str]:
    """The commands of the README's fenced ``bash``/``sh`` blocks (comments and prompts removed,
    continuation lines joined)."""
    text = README.read_text()
    lines: list[str] = []
    for block in re.findall(r"```(?:bash|sh|shell)\n(.*?)```", text, flags=re.S):
        block = block.replace("\\\n", " ")
        for raw in block.splitlines():
            line = raw.split(" #", 1)[0].strip() if not raw.lstrip().startswith("#") else ""
            if line:
                lines.append(line)
    return lines


def ros2_pilco_commands() -> list[list[str]]:
    out = []
    for line in shell_lines():
        for part in re.split(r"\s*(?:&&|;|\|)\s*", line):
            words = shlex.split(part)
            while words and "=" in words[0] and not words[0].startswith("-"):
                words = words[1:]  # VAR=value prefixes
            if words and Path(words[0]).name == "ros2-pilco":
                out.append(words[1:])
    return out


def test_the_readme_is_a_manual_of_at_most_10_kb():
    assert README.stat().st_size <= MAX_BYTES, README.stat().st_size


def test_the_readme_has_commands_to_check():
    assert len(ros2_pilco_commands()) >= 10


@pytest.mark.parametrize("argv", ros2_pilco_commands(), ids=lambda a: " ".join(a)[:60])
def test_every_ros2_pilco_command_in_the_readme_parses(argv):
    try:
        build_parser().parse_args(argv)
    except SystemExit as e:  # argparse's way of saying the command line is wrong
        pytest.fail(f"`ros2-pilco {' '.join(argv)}` does not parse (exit {e.code})")


def test_every_ros2_pilco_subcommand_in_the_readme_has_a_working_help():
    for command in sorted({argv[0] for argv in ros2_pilco_commands() if argv}):
        r = subprocess.run([sys.executable, "-m", "ros2_pilco.cli", command, "--help"], capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0 and "usage:" in r.stdout, (command, r.stderr)


def test_scripts_and_files_the_readme_names_exist():
    for line in shell_lines():
        words = shlex.split(line.split("|")[0])
        if not words or not (words[0].startswith("scripts/") or Path(words[0]).name == "ros2-pilco"):
            continue  # a workspace command (git, ln, colcon, source): its paths are the user's
        for word in words:
            if word.startswith("scripts/"):
                assert (ROOT / word).is_file() and (ROOT / word).stat().st_mode & 0o111, word
            elif word.startswith(("docs/", "ros2_pilco/", "security/", "launch/")):
                assert (ROOT / word).exists(), word
    for target in re.findall(r"\]\(((?:docs|security|launch|ros2_pilco)/[^)#\s]+)", README.read_text()):
        assert (ROOT / target).exists(), target
