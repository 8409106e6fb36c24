"""The command line's conventions: --version, `python -m wvn_plugins`, a description and the defaults in
every command's --help, help that points to docs the project ships, and commands that read only
presets.yaml, list plugins or check a config answering without importing torch."""

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

import wvn_plugins
from wvn_plugins.cli import build_parser
from tests.support.cli import WVN

ROOT = Path(__file__).parents[1]


def commands(parser: argparse.ArgumentParser, path=("wvn",)):
    """(the command's words, its parser) for every command and sub-command."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from commands(sub, path + (name,))


def test_version_from_the_console_script_and_from_python_m():
    for argv in ([WVN, "--version"], [sys.executable, "-m", "wvn_plugins", "--version"]):
        done = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == f"wvn-plugins {wvn_plugins.__version__}"


def test_python_m_runs_the_same_commands():
    done = subprocess.run([sys.executable, "-m", "wvn_plugins", "presets"], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout == subprocess.run([WVN, "presets"], capture_output=True, text=True, timeout=120).stdout
    assert "usage: python -m wvn_plugins" in subprocess.run(
        [sys.executable, "-m", "wvn_plugins", "--help"], capture_output=True, text=True, timeout=120).stdout


@pytest.mark.parametrize("path", [" ".join(p) for p, _ in commands(build_parser())])
def test_every_command_has_a_description_and_shows_its_defaults(path):
    parser = dict((" ".join(p), sub) for p, sub in commands(build_parser()))[path]
    assert parser.description, f"`{path} --help` has no description"
    text = " ".join(parser.format_help().split())
    assert "SPEC" not in text, f"`{path} --help` points to a SPEC the project does not ship"
    for action in parser._actions:
        if action.default in (None, False, [], argparse.SUPPRESS) or action.help == argparse.SUPPRESS:
            continue
        flag = action.option_strings[0] if action.option_strings else action.dest
        shown = str(action.default)
        assert re.search(rf"\(default:? {re.escape(shown)}\b", text) or f"default {shown}" in text, \
            f"`{path} --help`: {flag} does not show its default {shown!r}"


def test_docs_point_to_shipped_pages_not_to_spec_sections():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    found = [f"{p.relative_to(ROOT)}:{n}" for p in pages for n, line in enumerate(p.read_text().splitlines(), 1)
             if re.search(r"\bSPEC\b", line)]
    assert not found, f"these lines point to a SPEC the project does not ship: {found}"
    for page in pages:  # and every docs/ page they link to exists
        for target in re.findall(r"\]\((docs/[\w.-]+\.md|[\w.-]+\.md)\)", page.read_text()):
            assert (page.parent / target).is_file() or (ROOT / target).is_file(), f"{page.name} -> {target}"


@pytest.mark.parametrize("args, shows", [
    (["presets"], "paper-stego"),
    (["plugins"], "stego_knn"),
    (["config", "show", "offline"], "slic"),
    (["config", "show", "paper-stego"], "stego_knn"),  # stego, stego_knn and pixel: their params checked
    (["config", "show", "dino-random"], "random"),
])
def test_commands_that_list_or_check_answer_without_importing_torch(args, shows):
    """They import every built-in plugin module (and check params against its class) but build none."""
    code = (f"import sys; from wvn_plugins.cli import main; code = main({args!r}); "
            "heavy = [m for m in ('torch', 'timm', 'torchvision') if m in sys.modules]; "
            "sys.exit(f'imported {heavy}' if heavy else code)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert shows in done.stdout
