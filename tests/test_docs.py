"""The README and docs/: relative links and #anchors resolve, the README stays short, LICENSE and CITATION.cff exist."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
README_MAX_LINES = 400

FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.M | re.S)
CODE_SPAN = re.compile(r"(`+)(?!`).+?(?<!`)\1(?!`)", re.S)
# [text](target) and ![alt](target), an optional "title" after the target; reference definitions `[ref]: target`
INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_DEFINITION = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", re.M)
HEADING = re.compile(r"^ {0,3}#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)
HTML_ANCHOR = re.compile(r"<a\s+(?:name|id)=\"([^\"]+)\"", re.I)
SCHEME = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto: ... : not a file of this repository


def prose(text: str) -> str:
    """The text without fenced code blocks and code spans, where a `[x](y)` is code, not a link."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def link_targets(text: str) -> list[str]:
    """Every link and image target of a markdown text, outside code."""
    body = prose(text)
    return INLINE_LINK.findall(body) + REFERENCE_DEFINITION.findall(body)


def heading_text(markdown: str) -> str:
    """What a heading renders as: code spans' contents kept, link targets and emphasis markers dropped."""
    text = re.sub(r"`+([^`]*)`+", r"\1", markdown)
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return re.sub(r"[*_]{1,3}(\S(?:.*?\S)?)[*_]{1,3}", r"\1", text)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lowercase, punctuation other than - and _ removed, each space a hyphen."""
    return re.sub(r"[^\w\- ]", "", heading_text(heading).strip().lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every anchor a markdown file offers; a repeated heading gets -1, -2, ... as on GitHub."""
    seen: dict[str, int] = {}
    found = set(HTML_ANCHOR.findall(text))
    for heading in HEADING.findall(FENCE.sub("", text)):
        base = slug(heading)
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def broken_links(source: Path, text: str, root: Path) -> list[str]:
    """The relative links of ``text`` (from file ``source``) that name no file or directory under ``root``, or an
    anchor that their markdown file lacks; each as one line naming the source and the target."""
    broken = []
    for target in link_targets(text):
        if SCHEME.match(target):
            continue
        path_part, _, anchor = target.partition("#")
        path = (source.parent / path_part).resolve() if path_part else source.resolve()
        if not path.exists() or not path.is_relative_to(root.resolve()):
            broken.append(f"{source.name}: {target}: no such file")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path.read_text()):
            broken.append(f"{source.name}: {target}: no heading '#{anchor}' in {path.name}")
    return broken


# --- the checker itself: it must be able to fail ---


def test_the_slug_follows_githubs_rules():
    assert slug("Fig. 1, Hopper (reduced)") == "fig-1-hopper-reduced"
    assert slug("The local update: `fedora bench`") == "the-local-update-fedora-bench"
    assert slug("Hyper-parameters (defaults are the paper's)") == "hyper-parameters-defaults-are-the-papers"
    assert slug("π_prev") == "π_prev"
    assert slug("A [linked](x.md) *word*") == "a-linked-word"
    assert anchors("# Usage\n## Usage\n```\n# not a heading\n```\n") == {"usage", "usage-1"}


def test_the_checker_flags_a_missing_file_and_a_missing_heading(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "guide.md").write_text("# Guide\n\n## Install it\n")
    (tmp_path / "figure.png").write_bytes(b"")
    source = tmp_path / "README.md"
    sample = """# Top
[good](docs/guide.md) [good anchor](docs/guide.md#install-it) ![image](figure.png) [here](#top)
[web](https://example.org/missing.md) `[code](not/a/link.md)`
```
[fenced](also/not/a/link.md)
```
[gone](docs/missing.md) ![lost](lost.png) [bad anchor](docs/guide.md#install) [nowhere](#bottom)
[outside](../elsewhere.md)
[ref]: docs/nothing.md
"""
    source.write_text(sample)
    assert broken_links(source, sample, tmp_path) == [
        "README.md: docs/missing.md: no such file",
        "README.md: lost.png: no such file",
        "README.md: docs/guide.md#install: no heading '#install' in guide.md",
        "README.md: #bottom: no heading '#bottom' in README.md",
        "README.md: ../elsewhere.md: no such file",
        "README.md: docs/nothing.md: no such file",
    ]


# --- the project's documents ---


def test_every_relative_link_in_the_readme_and_docs_resolves():
    assert DOCS, "docs/*.md exist"
    broken = [line for page in [README, *DOCS] for line in broken_links(page, page.read_text(), ROOT)]
    assert not broken, "\n".join(broken)


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / target.partition("#")[0]).resolve() for target in link_targets(README.read_text())}
    assert not [page.name for page in DOCS if page.resolve() not in linked]


def test_the_readme_stays_a_front_door():
    lines = README.read_text().count("\n")
    assert lines < README_MAX_LINES, f"README.md has {lines} lines; move detail to docs/ (limit {README_MAX_LINES})"
    assert "![" in prose(README.read_text()), "the README shows one results figure"


def test_license_is_apache_2_and_citation_cff_has_the_required_keys():
    license_text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in license_text and "Version 2.0, January 2004" in license_text
    assert "END OF TERMS AND CONDITIONS" in license_text
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    missing = {"cff-version", "message", "title", "authors", "preferred-citation"} - set(citation)
    assert not missing, f"CITATION.cff: missing {sorted(missing)}"
    assert citation["cff-version"] == "1.2.0" and citation["license"] == "Apache-2.0"
    paper = citation["preferred-citation"]
    assert {"type", "title", "authors"} <= set(paper) and paper["authors"], "CITATION.cff: preferred-citation"
    assert (ROOT / "CHANGELOG.md").read_text().count("## [Unreleased]") == 1
