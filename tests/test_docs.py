"""The README and the docs pages: short README, links that resolve, commands that parse as written.

Every ``audible-shapes ...`` command quoted in README.md, CHANGELOG.md or docs/*.md (in ```bash blocks or inline
code) is parsed by the real command line (argparse), so a renamed flag or subcommand fails here; quoted scripts
(``bash scripts/...``, ``python benchmarks/...``) must exist. Placeholders in capitals (DIR, CKPT) and elisions
(``...``, ``a|b``) mark templates, which are skipped.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_TEMPLATE = re.compile(r"\.\.\.|\||\[|\]|<|>|\b[A-Z][A-Z0-9_]{2,}\b")


def _code(text: str) -> list[str]:
    """Command lines in ```bash blocks and in inline code spans."""
    lines = []
    for block in re.findall(r"```(?:bash|sh|console)?\n(.*?)```", text, flags=re.S):
        block = re.sub(r"\\\n\s*", " ", block)  # continuation lines
        lines += [line.split("  #")[0].strip() for line in block.splitlines()]
    lines += re.findall(r"(?<!`)`([^`\n]+)`(?!`)", text)
    return [line for line in lines if line]


def _commands() -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        for line in _code(page.read_text(encoding="utf-8")):
            match = re.match(r"^(?:\.venv/bin/)?audible-shapes\s+(\S.*)$", line)
            # a bare subcommand name in prose names the command, it is not an invocation
            if match and not _TEMPLATE.search(match.group(1)) and len(match.group(1).split()) > 1:
                found.append((page.name, match.group(1)))
    return sorted(set(found))


def test_readme_is_short_and_starts_with_the_two_commands():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines; move details to docs/"
    block = lines[lines.index("```bash") + 1: lines.index("```")]
    assert [line.split("#")[0].strip() for line in block] == ["bash scripts/quickstart.sh", "bash scripts/test.sh"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves(page):
    broken = []
    for target in _LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        if not path.exists():
            broken.append(target)
    assert broken == [], f"{page.name}: links to missing files {broken}"


def test_quoted_commands_parse_with_the_real_command_line():
    from experiments.cli import build_parser

    parser = build_parser()
    commands = _commands()
    assert len(commands) > 20, "the docs quote the main commands"
    failed = []
    for page, command in commands:
        try:
            parser.parse_args(shlex.split(command))
        except (SystemExit, ValueError):
            failed.append(f"{page}: audible-shapes {command}")
    assert failed == []


def test_quoted_scripts_exist():
    missing = []
    for page in PAGES:
        for line in _code(page.read_text(encoding="utf-8")):
            for match in re.finditer(r"(?:bash|python)\s+((?:scripts|benchmarks)/[\w./-]+)", line):
                if not (ROOT / match.group(1)).is_file():
                    missing.append(f"{page.name}: {match.group(1)}")
    assert missing == []
