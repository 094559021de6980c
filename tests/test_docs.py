"""The derivations users need live in the repository: every docs/ page a source file points to exists, and
nothing points outside the repository (the brief's ../shared is background for developers only)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tracked() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / p for p in out.split() if p.endswith((".py", ".md", ".toml", ".c"))]


def test_nothing_cites_a_path_outside_the_repository():
    bad = [str(p.relative_to(ROOT)) for p in _tracked() if p.is_file() and "../shared" in p.read_text(errors="ignore")
           and p.name != "test_docs.py"]
    assert bad == []


def test_every_cited_docs_page_exists():
    cited = set()
    for p in _tracked():
        if p.is_file():
            cited |= set(re.findall(r"docs/[A-Za-z0-9_\-]+\.md", p.read_text(errors="ignore")))
    assert cited, "no source cites a docs/ page"
    missing = sorted(c for c in cited if not (ROOT / c).is_file())
    assert missing == []
