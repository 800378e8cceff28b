"""Every section citation in the code and the docs resolves, and "§" is never ambiguous.

Code and docs cite ``docs/design.md §N(.M)``, ``docs/domains.md §N.M`` and "paper §N", as
the introductions of both docs say. These tests read the two docs' numbered headings and
check every citation in ``src/``, ``tests/``, ``README.md`` and ``docs/`` against them: a
cited section must exist, a "§" must say whose section it is (inside ``docs/design.md`` and
``docs/domains.md`` a bare "§N" means the file itself), a paper section must be one of the
paper's (1–6), and the team's former internal specs are never cited. Recorded run folders
under ``docs/results/*/`` are data written by past runs and are not checked.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = {"docs/design.md": ROOT / "docs" / "design.md",
        "docs/domains.md": ROOT / "docs" / "domains.md"}
PAPER_SECTIONS = range(1, 7)
"""The paper's sections: 1 introduction ... 5 results, 6 future work."""

_HEADING = re.compile(r"^#{2,3} (\d+(?:\.\d+)?) ", re.MULTILINE)
_NUM = r"§\d+(?:\.\d+)?"
_MORE = rf"(?:\s*(?:,\s*(?:and\s+)?|\s+and\s+|\s*[–/-]\s*){_NUM})*"
_PREFIX = (r"docs/design\.md|docs/domains\.md|[Pp]aper(?:'s|’s)?|Forbes & Andre"
           r'|continuous domains",')
_GROUP = re.compile(rf"(?:(?P<prefix>{_PREFIX})\s+)?(?P<refs>{_NUM}{_MORE})")
_OLD_SPECS = re.compile(r"\b(?:DOMAINS|DESIGN|STYLE)(?:\.md\b|\s+§)")
_QUOTED = re.compile(r'docs/(?:design|domains)\.md`{0,2},?\s+"')
"""The quoted-heading form (``docs/design.md, "Some section"``): cite the number instead."""


def _sections(path: Path) -> set[str]:
    return set(_HEADING.findall(path.read_text(encoding="utf-8")))


SECTIONS = {name: _sections(path) for name, path in DOCS.items()}


def _files() -> Iterator[Path]:
    yield from sorted((ROOT / "src").rglob("*.py"))
    yield from sorted(p for p in (ROOT / "tests").rglob("*.py") if p.name != "test_docs.py")
    yield ROOT / "README.md"
    yield from sorted((ROOT / "docs").glob("*.md"))
    yield ROOT / "docs" / "results" / "README.md"


def _flat(text: str) -> str:
    """The text with each line break (and a comment's ``#``) read as one space, so that a
    citation wrapped over two lines is one string."""
    return re.sub(r"[ \t]*\n[ \t]*(?:#[ \t]*)?", " ", text)


def citations(text: str, home: str | None) -> Iterator[tuple[str | None, str, str]]:
    """``(document, section, context)`` for every "§" in ``text``.

    ``document`` is ``"paper"``, ``"docs/design.md"`` or ``"docs/domains.md"``; ``home`` is
    the document a bare "§N" means (``None`` outside the two docs: a bare "§" is then
    ambiguous and yields document ``None``).
    """
    for m in _GROUP.finditer(_flat(text)):
        prefix = m.group("prefix")
        if prefix is None:
            doc = home
        elif prefix.startswith("docs/"):
            doc = prefix
        else:
            doc = "paper"
        context = m.string[max(m.start() - 60, 0):m.end() + 10]
        for num in re.findall(r"§(\d+(?:\.\d+)?)", m.group("refs")):
            yield doc, num, context


def _problems(path: Path) -> Iterator[str]:
    rel = path.relative_to(ROOT).as_posix()
    text = path.read_text(encoding="utf-8")
    for m in _OLD_SPECS.finditer(text):
        yield f"cites an internal spec: {text[max(m.start() - 40, 0):m.end() + 20]!r}"
    for m in _QUOTED.finditer(text):
        yield f"cites a heading by name, not number: {text[m.start():m.end() + 40]!r}"
    for doc, num, context in citations(text, rel if rel in DOCS else None):
        if doc is None:
            yield f"bare §{num} (paper §N or docs/...md §N?): {context!r}"
        elif doc == "paper":
            if int(num.split(".")[0]) not in PAPER_SECTIONS:
                yield f"paper §{num} does not exist: {context!r}"
        elif num not in SECTIONS[doc]:
            yield f"{doc} has no §{num}: {context!r}"


def test_the_docs_have_numbered_sections() -> None:
    for name, path in DOCS.items():
        text = path.read_text(encoding="utf-8")
        numbers = _HEADING.findall(text)
        assert len(numbers) == len(set(numbers)) > 10, f"{name}: missing or repeated numbers"


def test_the_citation_parser() -> None:
    text = ("(paper §3.1, §4; docs/design.md §3.7–§3.13) and ``docs/domains.md\n"
            "    §2.8`` from §2")
    assert list((d, n) for d, n, _ in citations(text, None)) == [
        ("paper", "3.1"), ("paper", "4"), ("docs/design.md", "3.7"),
        ("docs/design.md", "3.13"), ("docs/domains.md", "2.8"), (None, "2")]


def test_a_section_that_does_not_exist_is_reported() -> None:
    refs = citations("docs/domains.md §8.17, §4.7 and docs/design.md §6.4", None)
    assert [(d, n) for d, n, _ in refs if d and n not in SECTIONS[d]] == [
        ("docs/domains.md", "8.17")]


@pytest.mark.parametrize("path", list(_files()), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_citation_resolves(path: Path) -> None:
    problems = list(_problems(path))
    assert not problems, "\n".join(problems)


def test_every_import_the_readme_shows_works():
    """Each ``from lazyrl... import ...`` and ``import lazyrl...`` in the README (code blocks
    and inline) imports, and each class it names in backticks can be imported from the
    package the README's sentence gives or from ``lazyrl.agents``."""
    import importlib

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    froms = re.findall(r"from (lazyrl[\w.]*) import ([\w, ]+)", text)
    assert froms, "the README shows no import"
    for module, names in froms:
        mod = importlib.import_module(module)
        for name in (n.strip() for n in names.split(",")):
            assert hasattr(mod, name), f"from {module} import {name}"
    for module in re.findall(r"^import (lazyrl[\w.]*)", text, flags=re.M):
        importlib.import_module(module)
    import builtins

    import lazyrl.agents

    for cls in set(re.findall(r"`([A-Z][a-z]+(?:[A-Z][a-z]+)+)`", text)):
        if hasattr(builtins, cls):  # ValueError and friends
            continue
        assert hasattr(lazyrl.agents, cls) or hasattr(lazyrl, cls), cls
