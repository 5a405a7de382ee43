"""Every ```python block of README.md and docs/*.md runs as written.

The blocks of one file run in order in one namespace (a later block may use an earlier one's
names), in a fresh folder holding a link to the repository's ``examples/``. A block that
cannot run here says so on the line before its fence, ``<!-- docs-test: skip (why) -->``
(e.g. it needs a real CAN arm).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIP = re.compile(r"<!--\s*docs-test:\s*skip\b(.*?)-->")


def python_blocks(text: str) -> list[tuple[int, str, str | None]]:
    """``(first line number, code, skip reason or None)`` of every ```python block."""
    lines = text.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        if lines[i].strip() == "```python":
            before = next((line for line in reversed(lines[:i]) if line.strip()), "")
            skip = SKIP.search(before)
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip() == "```")
            code = "\n".join(lines[i + 1 : end]) + "\n"
            blocks.append((i + 2, code, skip.group(1).strip(" ()") if skip else None))
            i = end
        i += 1
    return blocks


def test_blocks_are_found_with_their_skip_reasons():
    text = "x\n```python\na = 1\n```\n<!-- docs-test: skip (needs an arm) -->\n```python\nb\n```\n"
    assert python_blocks(text) == [(3, "a = 1\n", None), (7, "b\n", "needs an arm")]


@pytest.mark.parametrize("doc", DOCS, ids=[p.name for p in DOCS])
def test_python_blocks_run(doc, tmp_path, monkeypatch):
    blocks = python_blocks(doc.read_text())
    if not blocks:
        pytest.skip(f"{doc.name} has no python block")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    namespace: dict = {"__name__": "__docs__"}
    for line, code, skip in blocks:
        if skip is None:
            exec(compile(code, f"{doc.name}:{line}", "exec"), namespace)
