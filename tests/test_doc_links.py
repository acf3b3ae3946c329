"""Every relative link in the README and docs/ leads to a file of the repository.

The README is the newcomer's path into docs/; a page renamed or never written would leave
them at a dead end, and nothing else would notice. Links to other hosts and anchors alone
are not checked (no network here; headings are free to change).
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def pages() -> list[Path]:
    return [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").glob("*.md"))]


def dead_links(page: Path, text: str) -> list[str]:
    dead = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        if not (page.parent / target.split("#", 1)[0]).exists():
            dead.append(f"{page.relative_to(REPO)}: {target}")
    return dead


def test_every_relative_link_leads_to_a_file() -> None:
    dead = [link for page in pages() for link in dead_links(page, page.read_text("utf-8"))]
    assert not dead, "dead links:\n" + "\n".join(dead)


def test_the_check_finds_a_dead_link() -> None:
    readme = REPO / "README.md"
    assert dead_links(readme, "see [it](docs/no-such-page.md)") == [
        "README.md: docs/no-such-page.md"
    ]
    assert dead_links(readme, "[ok](docs/DESIGN.md#2) [web](https://example.org) [a](#x)") == []
