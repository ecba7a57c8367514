"""The README's and CONTRIBUTING.md's links lead somewhere: a file of the repository and, into a page, a heading.

The docs pages' own links are checked by ``mkdocs build --strict`` (.ci/run); these two pages are outside the site.
"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """The anchor Python-Markdown's table of contents (MkDocs) and GitHub give a heading."""
    text = unicodedata.normalize("NFKD", heading).encode("ascii", "ignore").decode()
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.M | re.S)
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.+?)\s*$", text, flags=re.M)}


LINKS = [
    (page.name, target)
    for page in (ROOT / "README.md", ROOT / "CONTRIBUTING.md")
    for target in LINK.findall(page.read_text())
    if not re.match(r"[a-z]+:", target)  # not https: or mailto:
]


def test_the_slug_is_the_toc_one():
    assert slug("The paper's experiment") == "the-papers-experiment"
    assert (
        slug("Faults: bad input, workers, communication and timing")
        == "faults-bad-input-workers-communication-and-timing"
    )


@pytest.mark.parametrize(("page", "target"), LINKS, ids=[f"{p} {t}" for p, t in LINKS])
def test_every_link_leads_somewhere(page, target):
    path, _, anchor = target.partition("#")
    file = ROOT / path
    assert file.is_file(), f"{page}: {target}: no file {path}"
    if anchor:
        assert anchor in anchors(file), f"{page}: {target}: {path} has no heading #{anchor}"


def test_the_readme_stays_a_front_door():
    assert len((ROOT / "README.md").read_bytes()) <= 12_000  # the details belong in docs/
