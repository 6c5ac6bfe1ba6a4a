"""The README and the manual in docs/: size, relative links and anchors, and cited paths.

`mkdocs build --strict` (run by .ci/run) checks the links between the pages of docs/; these
tests also cover the README, which lives outside the MkDocs tree, and the repository paths the
text names, which MkDocs does not know about.
"""

from __future__ import annotations

import re
import unicodedata
from pathlib import Path

import pytest

from tests.helpers import ROOT

README = ROOT / "README.md"
DOCS = ROOT / "docs"
README_MAX_BYTES = 12 * 1024

_FENCE = re.compile(r"^(```|~~~)")
_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
# a path inside the repository: one of its top-level folders, then anything path-like
_TOP = r"(?:app|calib_core|bench|scripts|docker|migrations|tests|docs|\.ci)"
_CITED = re.compile(rf"(?<![\w/.:-]){_TOP}/[\w./-]*")


def _pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("**/*.md"))]


def _prose_lines(text: str) -> list[str]:
    """The lines outside fenced code blocks."""
    out, fenced = [], False
    for line in text.splitlines():
        if _FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append(line)
    return out


def _slug(heading: str) -> str:
    """The anchor Python-Markdown's toc extension (MkDocs' default) gives a heading."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = text.replace("`", "").replace("*", "")
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors_of(page: Path) -> set[str]:
    """Every heading anchor of a Markdown page (a repeated heading gets _1, _2, ...)."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for line in _prose_lines(page.read_text(encoding="utf-8")):
        m = _HEADING.match(line)
        if not m:
            continue
        slug = _slug(m.group(2))
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}_{n}")
    return out


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def broken_links(page: Path) -> list[str]:
    """Relative links of ``page`` whose file or anchor does not exist."""
    problems = []
    for line in _prose_lines(page.read_text(encoding="utf-8")):
        for target in _LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            path_part, _, anchor = target.partition("#")
            dest = (page.parent / path_part).resolve() if path_part else page
            if not dest.exists():
                problems.append(f"{target}: no file {_shown(dest)}")
            elif anchor and dest.suffix == ".md" and anchor not in anchors_of(dest):
                problems.append(f"{target}: no heading with anchor #{anchor}")
    return problems


def cited_paths(text: str) -> set[str]:
    """Repository paths a text names (``app/...``, ``bench/x.py``, ``docker/...``)."""
    return {m.rstrip(".,;:") for m in _CITED.findall(text)}


def test_readme_is_at_most_12_kb() -> None:
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; the manual belongs in docs/"


def test_readme_links_point_to_existing_files() -> None:
    links = [
        t for line in _prose_lines(README.read_text(encoding="utf-8")) for t in _LINK.findall(line)
    ]
    assert any(t.startswith("docs/") for t in links), "the README links the manual"
    assert broken_links(README) == []


@pytest.mark.parametrize("page", sorted(DOCS.glob("**/*.md")), ids=lambda p: p.name)
def test_manual_links_and_anchors_resolve(page: Path) -> None:
    assert broken_links(page) == []


@pytest.mark.parametrize("page", _pages(), ids=lambda p: p.name)
def test_cited_paths_exist(page: Path) -> None:
    missing = sorted(
        p for p in cited_paths(page.read_text(encoding="utf-8")) if not (ROOT / p).exists()
    )
    assert missing == [], f"{page.name} names paths that are not in the repository"


def test_every_manual_page_is_in_the_mkdocs_nav() -> None:
    nav = re.findall(r"^\s*-\s*[^:]+:\s*(\S+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.M)
    pages = {p.relative_to(DOCS).as_posix() for p in DOCS.glob("**/*.md")}
    assert pages == set(nav)


def test_the_checks_find_what_they_look_for(tmp_path: Path) -> None:
    """The helpers see a missing file, a missing anchor and a missing cited path."""
    (tmp_path / "b.md").write_text("# Some `code` heading (x)\n\n## Again\n\n## Again\n")
    page = tmp_path / "a.md"
    page.write_text(
        "[ok](b.md#some-code-heading-x) [dup](b.md#again_1) [web](https://example.org/x)\n"
        "[gone](c.md) [bad](b.md#nope)\n```\n[in code](d.md)\n```\n"
    )
    assert broken_links(page) == [
        f"c.md: no file {_shown(tmp_path / 'c.md')}",
        "b.md#nope: no heading with anchor #nope",
    ]
    assert cited_paths("see `app/` and bench/jobs.py, http://h/docs/x and app/nope.py.") == {
        "app/",
        "bench/jobs.py",
        "app/nope.py",
    }
