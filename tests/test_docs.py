"""The decision pages (docs/decisions/) and their citations: every `docs/decisions/PAGE.md ID` citation in the
tree names a heading of that page, every page is at most 450 lines, ids are unique and every entry's status is
`current` or `replaced by` an existing id (docs/decisions/README.md describes the scheme)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.paths import REPO as ROOT

DECISIONS = ROOT / "docs" / "decisions"
PREFIXES = {"errata": "ERR", "solver": "SOL", "allocators": "ALL", "plant": "PLT", "fcs-loop": "FCS", "wire": "WIR",
            "ground": "GND", "build": "BLD", "guidance": "GDN", "campaigns": "CMP",
            "timing": "TIM"}
MAX_LINES = 450
HEADING = re.compile(r"^### (?P<id>[A-Z]{3}-[0-9]+) \S", re.M)
STATUS = re.compile(r"^Status: (?P<status>.*)$", re.M)
ID = r"(?:" + "|".join(PREFIXES.values()) + r")-[1-9][0-9]*"
# `docs/decisions/PAGE.md ID`, the page and the id possibly on two lines (a comment's `#` between them)
CITATION = re.compile(r"docs/decisions/(?P<page>[a-z-]+)\.md`?(?:[ \t]*\n[ \t]*(?:#[ \t]*)?|[ \t]+)(?P<id>" + ID + ")")
PAGE_ONLY = re.compile(r"docs/decisions/(?P<page>[a-z-]+)\.md")
CITING = ["fcs", "sitl", "ground", "tools", "tests", "docs", "configs", "README.md", "Makefile"]
SUFFIXES = {".py", ".md", ".toml"}


def pages() -> dict[str, str]:
    return {p.stem: p.read_text() for p in sorted(DECISIONS.glob("*.md")) if p.name != "README.md"}


def entries(text: str) -> list[tuple[str, str]]:
    """(id, status) of every entry of a page, in order; the status line is the first line after the heading."""
    found = []
    for m in HEADING.finditer(text):
        after = text[text.index("\n", m.end()):].lstrip("\n")
        status = STATUS.match(after)
        found.append((m.group("id"), status.group("status") if status else ""))
    return found


def headings() -> dict[str, set[str]]:
    return {page: {i for i, _ in entries(text)} for page, text in pages().items()}


def citing_files() -> list[Path]:
    out = []
    for name in CITING:
        path = ROOT / name
        if path.is_file():
            out.append(path)
            continue
        out += [p for p in sorted(path.rglob("*")) if p.is_file() and p.suffix in SUFFIXES
                and "__pycache__" not in p.parts]
    return out


def test_the_pages_are_the_topics_and_each_is_at_most_450_lines() -> None:
    assert set(pages()) == set(PREFIXES)
    lengths = {page: text.count("\n") for page, text in pages().items()}
    assert max(lengths.values()) <= MAX_LINES, lengths


def test_ids_are_unique_numbered_in_order_and_carry_their_page_prefix() -> None:
    seen: set[str] = set()
    for page, text in pages().items():
        ids = [i for i, _ in entries(text)]
        assert ids, page
        assert all(i.startswith(PREFIXES[page] + "-") for i in ids), (page, ids)
        numbers = [int(i.split("-")[1]) for i in ids]
        assert numbers == list(range(1, len(ids) + 1)), (page, numbers)
        assert not seen & set(ids)
        seen |= set(ids)
    assert len(seen) >= 100  # the 106 entries of the former single log, and more


def test_every_status_is_current_or_replaced_by_an_existing_other_id() -> None:
    known = set().union(*headings().values())
    for page, text in pages().items():
        for ident, status in entries(text):
            if status == "current":
                continue
            m = re.fullmatch(r"replaced by (" + ID + ")", status)
            assert m, (page, ident, status)
            assert m.group(1) in known and m.group(1) != ident, (page, ident, status)


def test_every_citation_in_the_tree_names_a_heading_of_its_page() -> None:
    known = headings()
    checked = 0
    for path in citing_files():
        text = path.read_text()
        for m in PAGE_ONLY.finditer(text):
            assert m.group("page") in known, f"{path.relative_to(ROOT)}: {m.group(0)}"
        for m in CITATION.finditer(text):
            where = f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}"
            assert m.group("id") in known[m.group("page")], f"{where}: {m.group('page')}.md has no {m.group('id')}"
            checked += 1
    assert checked >= 60


def test_ids_named_inside_the_pages_exist() -> None:
    known = headings()
    every = set().union(*known.values())
    for page, text in pages().items():
        for m in re.finditer(r"(?:(?P<page>[a-z-]+)\.md )?\b(?P<id>" + ID + r")\b", text):
            target = m.group("page")
            if target in known:
                assert m.group("id") in known[target], (page, m.group(0))
            else:
                assert m.group("id") in every, (page, m.group(0))


@pytest.mark.parametrize("name", CITING)
def test_no_citation_of_the_former_single_log_is_left(name: str) -> None:
    old = re.compile(r"(?<![\w/])(?:docs/)?decisions" + re.escape(".md"))
    paths = [ROOT / name] if (ROOT / name).is_file() else [p for p in citing_files() if p.is_relative_to(ROOT / name)]
    left = [f"{p.relative_to(ROOT)}:{p.read_text().count(chr(10), 0, m.start()) + 1}"
            for p in paths for m in old.finditer(p.read_text())]
    assert not left


def test_every_pointer_to_a_performance_section_names_a_section() -> None:
    sections = set(re.findall(r"^## (.+)$", (ROOT / "docs" / "performance.md").read_text(), re.M))
    pointer = re.compile(r'docs/performance\.md, "(?P<section>[^"]+)"')
    found = 0
    for path in citing_files():
        for m in pointer.finditer(path.read_text()):
            assert m.group("section") in sections, f"{path.relative_to(ROOT)}: {m.group(0)}"
            found += 1
    assert found >= 5


# --- the front door and the docs pages -------------------------------------------------------------------------
README_MAX_LINES = 250
CONTENTS_PAGES = ["operations.md", "formats.md", "results.md", "performance.md"]
LINK = re.compile(r"\[[^\]]*\]\((?P<target>[^)\s]+)\)")


def anchor(heading: str) -> str:
    """A heading's anchor as GitHub makes it: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {anchor(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", path.read_text(), re.M)}


def markdown_pages() -> list[Path]:
    return [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))


def test_the_readme_is_a_front_door_of_at_most_250_lines() -> None:
    text = (ROOT / "README.md").read_text()
    assert text.count("\n") <= README_MAX_LINES
    assert text.index("make demo") < text.index("## ") and text.index("make test") < text.index("## ")
    for page in CONTENTS_PAGES:
        assert f"docs/{page}" in text, page


@pytest.mark.parametrize("page", CONTENTS_PAGES)
def test_each_docs_page_opens_with_a_contents_list_of_its_sections(page: str) -> None:
    text = (ROOT / "docs" / page).read_text()
    head = text[:text.index("\n## ")]
    assert "Contents:" in head, page
    listed = {m.group("target")[1:] for m in LINK.finditer(head) if m.group("target").startswith("#")}
    sections = {anchor(m.group(1)) for m in re.finditer(r"^## (.+)$", text, re.M)}
    assert listed and listed <= anchors(ROOT / "docs" / page), (page, listed - anchors(ROOT / "docs" / page))
    assert len(sections - listed) <= 1, (page, sections - listed)  # at most one section left unlisted


def test_every_relative_link_names_a_file_of_the_clone_and_an_existing_heading() -> None:
    checked = 0
    for page in markdown_pages():
        for m in LINK.finditer(page.read_text()):
            target = m.group("target")
            if re.match(r"[a-z]+:", target):  # http(s):, mailto:
                continue
            file_part, _, fragment = target.partition("#")
            path = (page.parent / file_part).resolve() if file_part else page
            where = f"{page.relative_to(ROOT)}: {target}"
            assert path.exists() and path.is_relative_to(ROOT), where
            if fragment:
                assert fragment in anchors(path), where
            checked += 1
    assert checked >= 40


def test_nothing_points_at_the_design_file_a_clone_does_not_have() -> None:
    """The conventions, the wire protocol, the fault flags and the errata live in docs/ (docs/architecture.md);
    nothing in the tree cites the design file the project started from."""
    mention = re.compile(r"\bDES" + r"IGN\b|shared/DES" + r"IGN|shared\s+des" + r"ign\b")
    left = [f"{p.relative_to(ROOT)}:{p.read_text().count(chr(10), 0, m.start()) + 1}"
            for p in citing_files() + [ROOT / "pyproject.toml"] for m in mention.finditer(p.read_text())]
    assert not left


def _module_tree() -> tuple[set[str], set[str]]:
    """docs/architecture.md's module tree (§1, its first code block): the modules it names (``pkg/mod.py``) and the
    packages it describes as a whole (a ``dir/`` line with a description, e.g. ``control/``)."""
    lines = (ROOT / "docs" / "architecture.md").read_text().split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("plumbing/")) - 1
    end = lines.index("```", start + 1)
    named: set[str] = set()
    whole: set[str] = set()
    stack: list[str] = []
    for line in lines[start + 1:end]:
        indent = len(line) - len(line.lstrip())
        words = line.split()
        if not words or indent >= 20:  # a description's continuation line
            continue
        level = indent // 2
        if re.fullmatch(r"[a-z_]+/", words[0]):
            stack = stack[:level] + [words[0][:-1]]
            if len(words) > 1 and level > 0:
                whole.add("/".join(stack))
            continue
        for word in words:
            if not word.endswith(".py"):
                break
            named.add("/".join(stack[:level] + [word]))
    return named, whole


def test_the_module_tree_names_every_module_and_only_modules_that_exist() -> None:
    """Every module of plumbing/, fcs/, sitl/ and ground/ is in docs/architecture.md's tree (or in a package the
    tree describes as a whole), and every module the tree names exists."""
    named, whole = _module_tree()
    modules = {str(p.relative_to(ROOT)) for package in ("plumbing", "fcs", "sitl", "ground")
               for p in (ROOT / package).rglob("*.py") if "__pycache__" not in p.parts}
    assert not sorted(named - modules), "named in the tree, not in the code"
    unnamed = {m for m in modules - named
               if not m.endswith("/__init__.py") and not any(m.startswith(f"{w}/") for w in whole)}
    assert not sorted(unnamed), "in the code, not in docs/architecture.md's tree"
