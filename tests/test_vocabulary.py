"""The tracked text speaks of what curio is and measures, not of how it was built.

Every tracked text file (``git ls-files``: .py .md .toml .json .yml .yaml .txt .cfg, and ``.ci/run``) is
scanned for development-history words (:data:`HISTORY`): numbered development steps or issues, an issue's
targets and whether they were reached, numbered phases, run folders named after steps. Each hit is reported
as ``path:line: text``. Words such as a servo's "target" or ``stop`` in code are not history and pass.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUFFIXES = {".py", ".md", ".toml", ".json", ".yml", ".yaml", ".txt", ".cfg"}
EXTRA = {".ci/run"}

HISTORY = re.compile(
    "|".join(
        [
            r"\b(?:stop|issue)s?[ #-]?\d+\b",  # a numbered development step or issue (and ranges of them)
            r"\bthe issue[']s\b|\bthe issues? targets?\b",  # an issue's wording
            r"\b(?:this|that|each|every|since|at|from|until) stop\b",  # a step named by its place in time
            r"\btargets?,? (?:(?:is|are|was|were|not|now|all) )*met\b",  # whether a target was reached
            r"\b(?:not|is|was|were) met\b",
            r"\bphase \d+\b",  # a numbered phase
            r"\bruns/s\d+/",  # a run folder named after a step
        ]
    ),
    flags=re.IGNORECASE,
)
"""What counts as development history; each alternative is one kind."""


def tracked_text_files(root: Path = ROOT) -> list[Path]:
    """The text files git tracks under ``root`` that the scan reads."""
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    names = [n for n in out.decode("utf-8").split("\0") if n]
    return [root / n for n in names if Path(n).suffix in SUFFIXES or n in EXTRA]


def history_words(paths: list[Path], root: Path = ROOT) -> list[str]:
    """``path:line: text`` for every line of ``paths`` with a development-history word."""
    hits = []
    for path in paths:
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError):  # binary, or deleted but not yet staged
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if HISTORY.search(line):
                hits.append(f"{path.relative_to(root)}:{number}: {line.strip()[:160]}")
    return hits


def test_the_tracked_text_has_no_development_history() -> None:
    paths = tracked_text_files()
    assert len(paths) > 100 and ROOT / "README.md" in paths
    assert history_words(paths) == []


# The planted words are assembled from parts, so that this file itself holds none of them.
_STEP, _ISSUE = "st" + "op", "is" + "sue"


@pytest.mark.parametrize(
    "line",
    [
        f"## {_STEP.title()} 30: Table 1 re-measured",
        f"the {_STEP}-28 and {_STEP}-29 methods",
        f"same machine as {_STEP}s 23-29",
        f"({_ISSUE} 13)",
        f"the {_ISSUE}'s target",
        f"the {_ISSUE}s target",
        f"measured with this {_STEP}'s code",
        f"on by default since {_STEP} 20",
        "the learnable target, " + "me" + "t",
        "targets " + "not " + "me" + "t",
        "0.80x, not " + "me" + "t",
        "Seeds and sweeps (" + "phase" + " 2)",
        "python scripts/x.py --out runs/" + "s23/quick",
    ],
)
def test_a_planted_history_word_is_found_with_its_file_and_line(tmp_path: Path, line: str) -> None:
    planted = tmp_path / "notes.md"
    planted.write_text(f"# Notes\n\nclean text\n{line}\n", encoding="utf-8")
    assert history_words([planted], root=tmp_path) == [f"notes.md:4: {line}"]


@pytest.mark.parametrize(
    "line",
    [
        "the servo target of each joint",
        "if stop: break",
        "early stopping after 20 epochs; a member that stops leaves the stack",
        "max_epochs: int = 250  # stop after 250 epochs",
        "target_key=('next', 'state')",
        "issues with the display: set MUJOCO_GL=egl",
        "the thresholds are met by the variant",
        "runs/paper_20_blocks and runs/distractor",
        "a 95 % CI; meters and metres",
    ],
)
def test_ordinary_words_pass(tmp_path: Path, line: str) -> None:
    planted = tmp_path / "ok.py"
    planted.write_text(f"# {line}\n", encoding="utf-8")
    assert history_words([planted], root=tmp_path) == []


def test_the_scan_reads_each_kind_of_tracked_text_and_skips_binary_files(tmp_path: Path) -> None:
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    for name in ("a.py", "b.json", "c.toml", "d.yml", "e.txt", "f.cfg", "g.png", "h.bin"):
        (tmp_path / name).write_bytes(b"\x89PNG\x00\xff" if name.endswith((".png", ".bin")) else b"x = 1\n")
    (tmp_path / ".ci").mkdir()
    (tmp_path / ".ci" / "run").write_text(f"echo {_ISSUE} 7\n", encoding="utf-8")
    subprocess.run(["git", "add", "."], cwd=tmp_path, check=True)
    paths = tracked_text_files(tmp_path)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in paths) == [
        ".ci/run", "a.py", "b.json", "c.toml", "d.yml", "e.txt", "f.cfg"]
    assert history_words(paths, root=tmp_path) == [f".ci/run:1: echo {_ISSUE} 7"]
