"""The README and docs/ stay navigable: every relative link names a file that exists and every
``#anchor`` a heading of the page it points into (GitHub's heading slugs)."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_FENCE = re.compile(r"```.*?```", flags=re.S)
_HEADING = re.compile(r"^#+ (.*)$", flags=re.M)
_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for heading in _HEADING.findall(_FENCE.sub("", page.read_text(encoding="utf-8"))):
        slug = _slug(heading)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def broken_links(pages: list[Path]) -> list[str]:
    """Each relative link of ``pages`` whose file is missing or whose anchor names no heading."""
    bad = []
    for page in pages:
        for target in _LINK.findall(_FENCE.sub("", page.read_text(encoding="utf-8"))):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, fragment = target.partition("#")
            linked = (page.parent / path).resolve() if path else page.resolve()
            if not linked.exists():
                bad.append(f"{page.name}: {target} (no such file)")
            elif fragment and linked.suffix == ".md" and fragment not in _anchors(linked):
                bad.append(f"{page.name}: {target} (no such heading)")
    return bad


def test_the_readme_and_docs_have_no_broken_links() -> None:
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert len(pages) > 5
    assert broken_links(pages) == []


def test_a_missing_file_and_a_missing_heading_are_found(tmp_path: Path) -> None:
    (tmp_path / "b.md").write_text("# Table 1: the paper's ratio\n\n```\n# not a heading\n```\n", encoding="utf-8")
    page = tmp_path / "a.md"
    page.write_text(
        "[ok](b.md#table-1-the-papers-ratio) [gone](c.png) [bad](b.md#not-a-heading) "
        "[web](https://example.org/x#y) [self](#top)\n\n# Top\n",
        encoding="utf-8",
    )
    assert broken_links([page]) == ["a.md: c.png (no such file)", "a.md: b.md#not-a-heading (no such heading)"]


@pytest.mark.parametrize(
    ("heading", "slug"),
    [
        ("Twice the paper's memory blocks", "twice-the-papers-memory-blocks"),
        ("`pool_seeds.py` (10 seeds)", "pool_seedspy-10-seeds"),
        ("Where curiosity matters: the distractor scenario", "where-curiosity-matters-the-distractor-scenario"),
    ],
)
def test_slugs_follow_github(heading: str, slug: str) -> None:
    assert _slug(heading) == slug


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="needs the docs extra")
def test_the_site_builds_strictly(tmp_path: Path) -> None:
    """mkdocs.yml's site, with the API reference from the docstrings, builds with every warning an error."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "world_models" / "index.html").read_text(encoding="utf-8")
    assert "LSTMWorldModel" in api and "open_loop_forecast" in api  # the reference is generated from the docstrings
    assert (tmp_path / "site" / "artefacts" / "push" / "flip.gif").exists()
