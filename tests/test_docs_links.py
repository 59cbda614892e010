"""README.md is the front door (issue 25, item 10): at most 250 lines, and every relative link in it
and in docs/*.md leads somewhere: the file exists inside the repository and, for ``page.md#anchor``,
the anchor is a heading of that page under GitHub's slug rules."""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: The pages whose links are checked: the front door and every page it sends a reader to.
PAGES = (README, *sorted((ROOT / "docs").glob("*.md")))
MAX_README_LINES = 250

_FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
_INLINE_CODE = re.compile(r"(`+)(?!`).*?(?<!`)\1(?!`)", re.S)
#: ``[text](target)`` and ``![alt](target)``, an optional title after the target.
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+[\"'][^)]*[\"'])?\s*\)")
_HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)
_SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


@dataclass(frozen=True)
class BrokenLink:
    page: Path
    line: int
    target: str
    reason: str

    def __str__(self) -> str:
        shown = self.page.relative_to(ROOT) if self.page.is_relative_to(ROOT) else self.page
        return f"{shown}:{self.line}: {self.target} ({self.reason})"


def _blank(match: re.Match) -> str:
    return re.sub(r"[^\n]", " ", match.group(0))


def _without_blocks(text: str) -> str:
    """The text with its fenced blocks blanked (same length, newlines kept): a ``# comment`` in a
    shell block is no heading."""
    return _FENCE.sub(_blank, text)


def _without_code(text: str) -> str:
    """The text with fenced blocks and code spans blanked: ``[i](j)`` in code is no link."""
    return _INLINE_CODE.sub(_blank, _without_blocks(text))


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: its text (link targets dropped), lower-case, every
    character but letters, digits, marks, ``-``, ``_`` and spaces removed, each space a ``-``."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading).lower()
    kept = "".join(ch for ch in text
                   if ch.isalnum() or ch in "-_ " or unicodedata.category(ch).startswith("M"))
    return kept.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading anchor of ``page``; repeated headings get ``-1``, ``-2`` ... as on GitHub."""
    seen: dict[str, int] = {}
    found = set()
    for match in _HEADING.finditer(_without_blocks(page.read_text(encoding="utf-8"))):
        slug = github_slug(match.group(2))
        count = seen.get(slug, 0)
        found.add(slug if count == 0 else f"{slug}-{count}")
        seen[slug] = count + 1
    return found


def broken_links(page: Path, root: Path = ROOT) -> list[BrokenLink]:
    """The relative links of ``page`` that lead nowhere (external links are not followed)."""
    text = page.read_text(encoding="utf-8")
    searchable = _without_code(text)
    broken = []
    for match in _LINK.finditer(searchable):
        target = match.group(1)
        line = searchable.count("\n", 0, match.start()) + 1
        if _SCHEME.match(target):
            continue
        path_part, _, anchor = target.partition("#")
        destination = (page.parent / unquote(path_part)).resolve() if path_part else page
        if not destination.is_relative_to(root.resolve()):
            broken.append(BrokenLink(page, line, target, "outside the repository"))
        elif not destination.exists():
            broken.append(BrokenLink(page, line, target, "no such file"))
        elif anchor and destination.suffix == ".md" and unquote(anchor) not in anchors(destination):
            broken.append(BrokenLink(page, line, target, f"no heading #{anchor} in {destination.name}"))
    return broken


def test_the_readme_is_at_most_250_lines():
    count = len(README.read_text(encoding="utf-8").splitlines())
    assert count <= MAX_README_LINES, f"README.md has {count} lines (at most {MAX_README_LINES})"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    broken = broken_links(page)
    assert not broken, "\n".join(map(str, broken))


def test_the_readme_links_every_docs_page():
    """Nothing moved out of the README is out of reach: each docs page is one link away."""
    linked = {(README.parent / m.group(1).partition("#")[0]).resolve()
              for m in _LINK.finditer(_without_code(README.read_text(encoding="utf-8")))
              if not _SCHEME.match(m.group(1))}
    missing = [p.name for p in PAGES[1:] if p.resolve() not in linked]
    assert not missing, f"docs pages the README does not link: {missing}"


def test_github_slugs():
    assert github_slug("What `python -m cosim run` does") == "what-python--m-cosim-run-does"
    assert github_slug('Impulse against the predictive PD (issue 17: "never beaten by the PD")') == \
        "impulse-against-the-predictive-pd-issue-17-never-beaten-by-the-pd"
    assert github_slug("5. On Windows (Simulink, Dymola, OMSimulator)") == \
        "5-on-windows-simulink-dymola-omsimulator"
    assert github_slug("The [README](../README.md) and `input_delay_steps`") == \
        "the-readme-and-input_delay_steps"


def test_a_broken_link_is_found(tmp_path):
    """The checker itself: a missing file, a missing anchor, a link out of the tree are reported;
    links in code, external links and good anchors (a repeated heading's too) are not."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other\n\n## Part\n\n## Part\n", encoding="utf-8")
    page = tmp_path / "docs" / "page.md"
    page.write_text(
        "# Page\n\n"
        "[good](other.md#part-1) [self](#page) [web](https://example.org/missing.md)\n"
        "`[in code](missing.md)`\n\n```\n[in a block](missing.md)\n# not a heading\n```\n"
        "[gone](missing.md) [no anchor](other.md#nowhere) [out](../../outside.md)\n"
        "[not a heading](#not-a-heading)\n",
        encoding="utf-8")
    found = [(b.line, b.target) for b in broken_links(page, root=tmp_path)]
    assert found == [(10, "missing.md"), (10, "other.md#nowhere"), (10, "../../outside.md"),
                     (11, "#not-a-heading")]
