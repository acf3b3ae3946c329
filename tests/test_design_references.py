"""Design citations point at docs/DESIGN.md, and at sections it has.

Comments, docstrings, profiles and the README cite the design as "docs/DESIGN.md section N"
(or "sections N and M", "section N.M"). The design inputs the project was started from do
not ship with it, so a citation of any other DESIGN.md leads a reader nowhere; and a
section number that docs/DESIGN.md does not have (renumbered, or never written) is as
bad. Every tracked text file is scanned; the section numbers come from the document's own
numbered headings.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DESIGN = Path("docs") / "DESIGN.md"
THIS_FILE = Path(__file__).resolve().relative_to(REPO)  # its examples are not citations

HEADING = re.compile(r"^#{2,6}[ \t]+(\d+(?:\.\d+)*)\.?[ \t]", re.MULTILINE)
NUMBER = r"\d+(?:\.\d+)*"
# A citation may run over a line break inside a comment (``#``) and may quote the path in
# backticks; "sections 2-3", "sections 4.7 and 6.1" and "sections 1, 2 or 5" list several.
FILLER = r"[\s#`*]*"
CITATION = re.compile(
    rf"docs/DESIGN\.md{FILLER}sections?{FILLER}"
    rf"({NUMBER}(?:{FILLER}(?:,|and|or|-|–){FILLER}{NUMBER})*)",
    re.IGNORECASE,
)
ANY_DESIGN_DOC = re.compile(r"(?<![\w/.-])(?:[\w./-]*/)?DESIGN\.md", re.IGNORECASE)


def design_sections(text: str) -> set[str]:
    """The numbers of the document's numbered headings ("## 4. ...", "### 4.1 ...")."""
    return set(HEADING.findall(text))


def _line(text: str, offset: int) -> int:
    return text.count("\n", 0, offset) + 1


def cited_sections(text: str) -> list[tuple[int, str]]:
    """(line, section number) of every section a text cites in docs/DESIGN.md."""
    found = []
    for match in CITATION.finditer(text):
        for number in re.findall(NUMBER, match.group(1)):
            found.append((_line(text, match.start()), number))
    return found


def foreign_design_documents(text: str) -> list[tuple[int, str]]:
    """(line, name) of every DESIGN.md a text names other than docs/DESIGN.md."""
    return [
        (_line(text, match.start()), match.group(0))
        for match in ANY_DESIGN_DOC.finditer(text)
        if match.group(0) != "docs/DESIGN.md"
    ]


def tracked_texts() -> dict[Path, str]:
    """Every tracked file that is text, by its path in the repository."""
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: no tracked files to scan")
    listed = subprocess.run(
        ["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True
    ).stdout.decode()
    texts = {}
    for name in filter(None, listed.split("\0")):
        path = Path(name)
        if path == THIS_FILE or not (REPO / path).is_file():
            continue
        data = (REPO / path).read_bytes()
        if b"\0" in data:
            continue
        try:
            texts[path] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return texts


def test_the_checks_find_what_they_are_for() -> None:
    """The scanners themselves, on text written for them: a check that finds nothing in
    the repository must be one that would have found something."""
    sample = (
        "see DESIGN.md section 2 and /work/shared/DESIGN.md, not docs/DESIGN.md\n"
        "# the map (docs/DESIGN.md\n# section 6.1) and `docs/DESIGN.md` section 4.\n"
        "(docs/DESIGN.md sections 2-3 and 4.7)\n"
    )
    assert foreign_design_documents(sample) == [(1, "DESIGN.md"), (1, "/work/shared/DESIGN.md")]
    assert cited_sections(sample) == [(2, "6.1"), (3, "4"), (4, "2"), (4, "3"), (4, "4.7")]
    assert design_sections("## 1. One\n### 1.2 Two\n#### 1.2.3 Three\n## Four\n") == {
        "1",
        "1.2",
        "1.2.3",
    }


def test_the_design_numbers_its_sections_in_order() -> None:
    """Top-level sections run 1, 2, 3 ... and every subsection's parent exists, so a
    number that a citation gets right today is not silently reused."""
    text = (REPO / DESIGN).read_text(encoding="utf-8")
    sections = HEADING.findall(text)
    top = [int(number) for number in sections if "." not in number]
    assert top == list(range(1, len(top) + 1)), top
    for number in sections:
        parent = number.rpartition(".")[0]
        assert not parent or parent in sections, f"section {number} has no section {parent}"
    assert len(sections) == len(set(sections)), "a section number is used twice"


def test_no_tracked_file_cites_another_design_document() -> None:
    foreign = [
        f"{path}:{line}: {name}"
        for path, text in tracked_texts().items()
        if path != DESIGN
        for line, name in foreign_design_documents(text)
    ]
    assert not foreign, "cite docs/DESIGN.md instead:\n" + "\n".join(foreign)


def test_every_cited_section_exists() -> None:
    texts = tracked_texts()
    sections = design_sections(texts[DESIGN])
    citations = [
        (path, line, number)
        for path, text in texts.items()
        for line, number in cited_sections(text)
    ]
    assert any(path.parts[0] == "gateway" for path, _, _ in citations), "no citation found in code"
    missing = [
        f"{path}:{line}: section {number}"
        for path, line, number in citations
        if number not in sections
    ]
    assert not missing, "docs/DESIGN.md has no such section:\n" + "\n".join(missing)
