"""The documentation holds together: every relative link in README.md and docs/*.md reaches a
file of the repository (and a heading, where it names one), and code and docs cite only pages
that are in the repository (docs/README.md lists them)."""

from __future__ import annotations

import re
import shutil
import subprocess
from functools import cache
from pathlib import Path

import pytest
from helpers import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
# [text](target) and ![alt](target), with an optional "title"; the text may hold `code`.
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
# Citations of documents that are not in the repository, or of the work behind it. Upstream
# bug reports are cited as "<project> issue #n" and stay allowed.
FORBIDDEN = {
    "DESIGN.md": re.compile(r"DESIGN\.md"),
    "reference/": re.compile(r"\breference/"),
    "../shared": re.compile(r"\.\./shared"),
    "issue": re.compile(r"\bissues?\b(?!\s*#)", re.IGNORECASE),
    "a section sign after a .md name (cite in-repo pages by #anchor)": re.compile(r"\.md\s*§"),
}
# A page named in code or a spec: docs/<page>.md or README.md, with an optional #anchor.
CODE_CITATION = re.compile(r"(?<![\w/.-])((?:docs/[\w.-]+|README)\.md)(#[\w-]+)?")


def _without_code(text: str) -> list[str]:
    """The page's lines outside fenced code blocks, with inline code spans blanked."""
    lines, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            lines.append("")
            continue
        lines.append("" if fenced else line)
    return lines


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: markup dropped, lower case, punctuation removed, spaces → '-'."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = text.strip().lower()
    text = "".join(c for c in text if c.isalnum() or c in " -_")
    return text.replace(" ", "-")


@cache
def anchors(page: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in _without_code(page.read_text()):
        m = HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return frozenset(out)


def links(page: Path) -> list[tuple[int, str]]:
    out = []
    for number, line in enumerate(_without_code(page.read_text()), start=1):
        line = re.sub(r"`[^`]*`", lambda m: m.group(0) if "](" in m.group(0) else "``", line)
        out += [(number, m.group(1)) for m in LINK.finditer(line)]
    return out


def _broken(page: Path, target: str) -> str | None:
    """Why ``target`` (a link on ``page``) does not resolve, or None."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, https:, mailto:
        return None
    path_part, _, anchor = target.partition("#")
    dest = (page.parent / path_part).resolve() if path_part else page
    try:
        dest.relative_to(REPO)
    except ValueError:
        return f"{target}: outside the repository"
    if not dest.exists():
        return f"{target}: no such file"
    if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
        return f"{target}: {dest.relative_to(REPO)} has no heading #{anchor}"
    return None


def repo_files() -> list[Path]:
    """Tracked files and untracked ones that are not ignored: what a commit would hold."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs a git checkout")
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout
    return [REPO / p for p in out.splitlines() if (REPO / p).is_file()]


def ignored(paths: list[Path]) -> set[Path]:
    """Those of ``paths`` that git ignores: a fresh clone would not have them."""
    if not paths or shutil.which("git") is None or not (REPO / ".git").exists():
        return set()
    rels = [str(p.relative_to(REPO)) for p in paths]
    proc = subprocess.run(
        ["git", "check-ignore", "--stdin"], cwd=REPO, input="\n".join(rels), capture_output=True, text=True
    )
    return {REPO / line for line in proc.stdout.splitlines()}


def test_pages_exist():
    assert (REPO / "README.md").is_file()
    assert len(PAGES) > 1, "docs/*.md is empty"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(page):
    problems, targets = [], []
    for number, target in links(page):
        if (why := _broken(page, target)) is not None:
            problems.append(f"{page.relative_to(REPO)}:{number}: {why}")
        elif not re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) and target.partition("#")[0]:
            targets.append((number, target, (page.parent / target.partition("#")[0]).resolve()))
    skipped = ignored([dest for _, _, dest in targets])
    problems += [
        f"{page.relative_to(REPO)}:{n}: {t}: ignored by git (a fresh clone lacks it)"
        for n, t, dest in targets
        if dest in skipped
    ]
    assert not problems, "\n".join(problems)


def test_no_citations_of_documents_outside_the_repository():
    this = Path(__file__).resolve()
    problems = []
    for path in repo_files():
        if path.suffix not in (".py", ".md", ".toml") or path.resolve() == this:
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
            for what, pattern in FORBIDDEN.items():
                if pattern.search(line):
                    problems.append(f"{path.relative_to(REPO)}:{number}: cites {what}: {line.strip()[:120]}")
    assert not problems, "\n".join(problems)


def test_pages_cited_in_code_exist():
    problems = []
    for path in repo_files():
        if path.suffix not in (".py", ".toml"):
            continue
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
            for m in CODE_CITATION.finditer(line):
                page, anchor = REPO / m.group(1), (m.group(2) or "")[1:]
                if not page.is_file():
                    problems.append(f"{path.relative_to(REPO)}:{number}: {m.group(0)}: no such page")
                elif anchor and anchor not in anchors(page):
                    problems.append(f"{path.relative_to(REPO)}:{number}: {m.group(0)}: no heading #{anchor}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("heading", "anchor"),
    [
        ("Frames and units", "frames-and-units"),
        ("Speed (`pake bench knf`)", "speed-pake-bench-knf"),
        ("`pake bench hlc` and train-hlc end to end", "pake-bench-hlc-and-train-hlc-end-to-end"),
        ("Identity: kinematic and full hashes", "identity-kinematic-and-full-hashes"),
        ("Refinement (beyond the paper)", "refinement-beyond-the-paper"),
    ],
)
def test_slug_follows_github(heading, anchor):
    assert slug(heading) == anchor
