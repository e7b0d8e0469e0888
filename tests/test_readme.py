"""The README's quick start is what CI runs: one bash block of exactly two lines."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]


def quick_start() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "README: no bash block under '## Quick start'"
    return block.group(1).strip().splitlines()


def test_quick_start_has_install_and_test_lines() -> None:
    lines = quick_start()
    assert len(lines) == 2
    assert "pip install" in lines[0] and "qgreedyucb " in lines[0]
    assert "pytest" in lines[1]
