"""The repository stands on its own: nothing it ships or documents points outside it.

Docstrings, comments, documents and the parameter files' notes cite the project's own
documents, by section where it matters (``docs/models.md §3.2``); every such citation must
name a file and a section that exist. The tracked files are those of ``git ls-files``; a
copy without git (an unpacked sdist) is walked instead.
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from clutch_gateway import calib, dbc, gateway, hil, plant

REPO = Path(__file__).resolve().parents[2]

#: Pointers out of the repository: the workspace's shared notes, by any spelling used so far.
#: Written with character classes so that this file does not match itself.
OUTSIDE = re.compile(r"\.\./shared|shared[/]reference|science[.]md|/work[/]shared")

#: Where to look when git cannot list the tracked files.
SOURCE_DIRS = ("benchmarks", "calib", "dbc", "deploy", "docs", "gateway", "hil", "plant", "tests")
TOP_FILES = ("Makefile", "README.md", "pyproject.toml")

#: ``docs/<name>.md``, possibly inside backticks or quotes.
DOC = re.compile(r"\bdocs/([\w-]+\.md)\b[`'\"]*")
#: The section list that may follow a document's name: ``§3``, ``§3.2, §9.4`` (across a line
#: break in a docstring or a TOML comment too).
SECTIONS = re.compile(r"(?:[ \t]*\n?[ \t#]*)§\d+(?:\.\d+)*(?:\s*,\s*§\d+(?:\.\d+)*)*")
SECTION = re.compile(r"§(\d+(?:\.\d+)*)")
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*)\.?\s", re.MULTILINE)


def tracked_files() -> list[Path]:
    """The repository's tracked files, or the source folders' files without git."""
    try:
        run = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z"], capture_output=True,
                             check=True, timeout=60)
        names = [n for n in run.stdout.decode("utf-8").split("\0") if n]
    except (OSError, subprocess.SubprocessError):
        names = []
    if names:
        return [REPO / n for n in names if (REPO / n).is_file()]
    files = [REPO / n for n in TOP_FILES if (REPO / n).is_file()]
    for folder in SOURCE_DIRS:
        files += [p for p in sorted((REPO / folder).rglob("*"))
                  if p.is_file() and "__pycache__" not in p.parts]
    return files


def texts(paths: list[Path]) -> Iterator[tuple[Path, str]]:
    """(path, text) of every file that is text (no NUL byte)."""
    for path in paths:
        data = path.read_bytes()
        if b"\0" not in data:
            yield path, data.decode("utf-8", errors="replace")


def outside_pointers(paths: list[Path]) -> list[str]:
    """``file:line: text`` of every line that points outside the repository."""
    found = []
    for path, text in texts(paths):
        for number, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                found.append(f"{path}:{number}: {line.strip()}")
    return found


def headings(doc: Path) -> set[str]:
    """Section numbers of the document's numbered headings (``## 3.`` and ``### 3.2`` give 3, 3.2)."""
    return set(HEADING.findall(doc.read_text(encoding="utf-8")))


def section_references(text: str) -> Iterator[tuple[int, str, tuple[str, ...]]]:
    """(line, document, sections) of every ``docs/<name>.md`` mention in ``text``."""
    for match in DOC.finditer(text):
        tail = SECTIONS.match(text, match.end())
        sections = tuple(SECTION.findall(tail.group())) if tail else ()
        yield text.count("\n", 0, match.start()) + 1, match.group(1), sections


def broken_references(paths: list[Path]) -> tuple[list[str], int]:
    """References to a missing document or section, and how many section references there are."""
    docs = REPO / "docs"
    known = {doc.name: headings(doc) for doc in docs.glob("*.md")}
    broken, count = [], 0
    for path, text in texts(paths):
        for line, name, sections in section_references(text):
            where = f"{path.relative_to(REPO) if path.is_relative_to(REPO) else path}:{line}"
            if name not in known:
                broken.append(f"{where}: docs/{name} does not exist")
                continue
            count += len(sections)
            broken += [f"{where}: docs/{name} has no section {s}" for s in sections if s not in known[name]]
    return broken, count


def test_no_tracked_file_points_outside_the_repository() -> None:
    files = tracked_files()
    assert {REPO / "README.md", REPO / "plant" / "params" / "hydraulics.toml"} <= set(files)
    assert outside_pointers(files) == []


def test_the_installed_packages_point_nowhere_outside_themselves() -> None:
    # Under `make test` these are the installed copies: the wheel's docstrings and data files.
    shipped = [p for pkg in (calib, dbc, gateway, hil, plant)
               for p in sorted(Path(pkg.__file__).parent.rglob("*"))
               if p.is_file() and p.suffix in {".py", ".toml", ".dbc"}]
    assert any(p.name == "hydraulics.toml" for p in shipped)
    assert outside_pointers(shipped) == []


def test_every_cited_document_and_section_exists() -> None:
    broken, count = broken_references(tracked_files())
    assert broken == []
    # The parameter files' notes and the models' docstrings cite docs/models.md by section.
    assert count > 50


def test_models_md_cross_references_its_own_sections() -> None:
    doc = REPO / "docs" / "models.md"
    known = headings(doc)
    cited = set(SECTION.findall(doc.read_text(encoding="utf-8")))
    assert {"1.3", "2.3", "3.2", "6.7", "7.1", "7.2", "8", "9.4"} <= known
    assert cited - known == set()


def test_clutch_plant_params_cites_the_repositorys_own_documents() -> None:
    run = subprocess.run([sys.executable, "-m", "clutch_gateway.plant", "params"],
                         capture_output=True, text=True,
                         check=False, timeout=120)
    assert run.returncode == 0, run.stderr
    assert OUTSIDE.search(run.stdout) is None
    lines = [line for line in run.stdout.splitlines() if "docs/models.md §" in line]
    assert len(lines) > 40
    for line in lines:
        refs = list(section_references(line))
        assert any(name == "models.md" and sections for _, name, sections in refs), line
        for _, name, sections in refs:
            assert set(sections) <= headings(REPO / "docs" / name), line
