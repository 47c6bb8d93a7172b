"""The Markdown pages point at things that exist, and read as documentation.

Every Markdown file of the repository (README.md, docs/, any other outside the build and
venv folders) is read as text:

- each link ``[text](target)`` and image ``![alt](target)`` that is not a web address must
  name a file or folder that exists, relative to the page (as GitHub resolves it); a
  ``#anchor`` on a Markdown target, or alone, must be one of that page's headings;
- each path in inline code that starts with ``docs/``, ``tests/`` or ``src/flex_`` (one
  word of the code span, without placeholders such as ``<pkg>`` or ``*``) must exist,
  relative to the repository (``src/rcl/...`` is another project's tree, and a path such
  as ``scripts/run_stack.sh`` in a package's row is relative to that package);
- README.md and docs/ name no issue number of this project (user-facing pages say what
  changed and why, never "issue 14");
- the README opens with the two commands (CI runs the second).

Fenced code blocks are skipped: they show commands and output, not references.
"""

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP_DIRS = {".git", ".venv", "venv", "build", "install", "log", "out", "node_modules",
             "__pycache__", ".pytest_cache", ".ruff_cache"}
PATH_PREFIXES = ("docs/", "src/", "tests/")

LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
CODE_SPAN = re.compile(r"(`+)(.+?)\1")
ISSUE = re.compile(r"\bissues?\s+#?\d+|(?<![\w/.-])#\d+\b", re.IGNORECASE)


def markdown_files() -> list[Path]:
    """Every Markdown file of the repository, outside venvs, builds and hidden folders."""
    found = []
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.startswith("."))
        found += [Path(folder) / f for f in sorted(files) if f.endswith(".md")]
    return found


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of the text outside fenced code blocks."""
    out, fence = [], None
    for n, line in enumerate(text.splitlines(), 1):
        m = re.match(r"\s*(```+|~~~+)", line)
        if m:
            if fence is None:
                fence = m.group(1)[0] * 3
            elif m.group(1).startswith(fence):
                fence = None
            continue
        if fence is None:
            out.append((n, line))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`|\*|_(?=\W)|(?<=\W)_", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The anchors of a Markdown page's headings (repeated headings get -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(page.read_text(encoding="utf-8")):
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        s = slug(m.group(1))
        k = seen.get(s, 0)
        seen[s] = k + 1
        out.add(s if k == 0 else f"{s}-{k}")
    return out


def _rel(path: Path, root: Path) -> str:
    return str(path.relative_to(root)) if path.is_relative_to(root) else str(path)


def link_problems(page: Path, root: Path = ROOT) -> list[str]:
    """Every link of a page whose target (or anchor) does not exist."""
    problems = []
    for n, line in prose_lines(page.read_text(encoding="utf-8")):
        for target in LINK.findall(line):
            if re.match(r"[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, mailto:, ...
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            where = f"{_rel(page, root)}:{n}: [{target}]"
            if not dest.exists():
                problems.append(f"{where}: no file {_rel(dest, root)}")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                problems.append(f"{where}: no heading #{anchor} in {_rel(dest, root)}")
    return problems


def code_path_problems(page: Path, root: Path = ROOT) -> list[str]:
    """Every repository path in inline code of a page that does not exist."""
    problems = []
    for n, line in prose_lines(page.read_text(encoding="utf-8")):
        for _, code in CODE_SPAN.findall(line):
            for word in code.split():
                word = word.strip(",;:()'\"")
                if not word.startswith(PATH_PREFIXES) or re.search(r"[<>*{}$\[\]|…]", word):
                    continue
                if word.startswith("src/") and not word.startswith("src/flex_"):
                    continue  # another project's source tree (e.g. rcl's src/rcl/security.c)
                if not (root / word).exists():
                    problems.append(f"{_rel(page, root)}:{n}: `{word}` does not exist")
    return problems


PAGES = markdown_files()
USER_PAGES = [p for p in PAGES if p == ROOT / "README.md" or p.parent == ROOT / "docs"]


def _id(page: Path) -> str:
    return str(page.relative_to(ROOT))


def test_the_pages_are_found():
    names = {_id(p) for p in PAGES}
    assert {"README.md", "docs/ARCHITECTURE.md", "docs/RUNNING.md"} <= names, names


@pytest.mark.parametrize("page", PAGES, ids=_id)
def test_every_relative_link_points_to_something_that_exists(page):
    problems = link_problems(page)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("page", PAGES, ids=_id)
def test_every_repository_path_in_inline_code_exists(page):
    problems = code_path_problems(page)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("page", USER_PAGES, ids=_id)
def test_user_pages_name_no_issue_number(page):
    hits = [f"{_id(page)}:{n}: {line.strip()}"
            for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
            if ISSUE.search(line)]
    assert not hits, "\n".join(hits)


def test_the_readme_opens_with_the_two_commands():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("# ")
    block = lines[lines.index("```") + 1:][:2]
    assert lines.index("```") <= 3, lines[:5]
    assert block == ["./scripts/setup.sh && .venv/bin/flexarm run --out out",
                     "./scripts/test.sh"], block


# ------------------------------------------------------------------ the checker itself


def _page(tmp_path, text, name="page.md"):
    page = tmp_path / name
    page.write_text(text, encoding="utf-8")
    return page


def test_the_checkers_catch_what_they_are_for(tmp_path):
    """A missing file, a missing anchor and a missing code path are each reported; a web
    link, an existing file, a heading's anchor and a path inside a fenced block are not."""
    (tmp_path / "docs").mkdir()
    _page(tmp_path / "docs", "# Other\n\n## The Python API\n", "OTHER.md")
    page = _page(tmp_path, "\n".join([
        "# Title",
        "[ok](docs/OTHER.md) [anchor](docs/OTHER.md#the-python-api) [self](#title)",
        "[web](https://example.com/x) ![gone](docs/gone.png) [bad](docs/OTHER.md#nope)",
        "`docs/OTHER.md` and `src/flex_missing.py`, `src/<pkg>/test/` is a placeholder",
        "```",
        "[fenced](nowhere.md) `src/flex_fenced_missing.py`",
        "```",
    ]))
    links = link_problems(page, tmp_path)
    assert len(links) == 2, links
    assert "docs/gone.png" in links[0] and "#nope" in links[1]
    paths = code_path_problems(page, tmp_path)
    assert paths == ["page.md:4: `src/flex_missing.py` does not exist"], paths


@pytest.mark.parametrize("text, hit", [
    ("the targets of issue 14", True), ("see issues 3", True), ("fixed in #12", True),
    ("rclpy#1209 is upstream", False), ("Figs. 5-10", False), ("an issue with DDS", False),
])
def test_the_issue_pattern(text, hit):
    assert bool(ISSUE.search(text)) is hit
