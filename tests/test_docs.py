"""The README and docs/ hold together: the README stays short and starts with the two commands CI
runs, every relative link resolves (and its anchor names a heading), the design and validation
pages exist, the CLI reference names every verb the parser has, and every ``docs/<page>.md#anchor``
the code cites names a heading of that page.

Each check is a small pure function of text, tested first on a planted mistake (so it can fail),
then on the repository's files.
"""

import argparse
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
README_MAX_BYTES = 8000
# CI (.ci/run) executes the command lines of the README's first fenced shell block: these two.
FIRST_BLOCK_COMMANDS = (
    "pip install -e . && phasefusion demo",
    'pip install -e ".[dev]" && python -m pytest -q',
)
FIRST_BLOCK_LANGUAGE = "bash"
SHELL_LANGUAGES = ("bash", "sh", "shell", "console")  # the fences .ci/run reads commands from
REQUIRED_PAGES = (
    "design.md", "validation.md", "cli.md", "run-file.md", "model.md", "gnss.md", "accelerometer.md",
    "montecarlo.md", "decisions.md", "limitations.md",
)
CLI_PAGE = DOCS / "cli.md"
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # http:, https:, mailto:, ...
FENCE = re.compile(r"^[ \t]*(```|~~~)[ \t]*([\w+-]*)[^\n]*$", re.MULTILINE)
INLINE_LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^[ \t]{0,3}\[[^\]]+\]:[ \t]*<?(\S+?)>?(?:[ \t]+\"[^\"]*\")?[ \t]*$", re.MULTILINE)
INLINE_CODE = re.compile(r"`[^`\n]*`")
HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t#]*$", re.MULTILINE)
CODE_CITATION = re.compile(r"docs/([\w.-]+\.md)#([\w-]+)")  # as docstrings cite the design of record
CODE_FOLDERS = ("phasefusion", "kalman_baseline", "smoother", "eval", "bench", "tests")


def doc_pages() -> list[Path]:
    """README.md and every page directly in docs/ (docs/staging/ is not published)."""
    return [README] + sorted(DOCS.glob("*.md"))


def fenced_blocks(text: str) -> list[tuple[str, list[str]]]:
    """(language, lines) of every fenced code block, in order; an unclosed fence runs to the end."""
    blocks, lines, language, closer = [], [], None, None
    for line in text.splitlines():
        match = FENCE.match(line)
        if language is None:
            if match:
                language, closer, lines = match.group(2).lower(), match.group(1), []
        elif match and match.group(1) == closer and not match.group(2):
            blocks.append((language, lines))
            language = None
        else:
            lines.append(line)
    if language is not None:
        blocks.append((language, lines))
    return blocks


def first_shell_block(text: str) -> tuple[str, list[str]] | None:
    """The first fenced block in a shell language (as CI reads it), or None."""
    return next(((lang, lines) for lang, lines in fenced_blocks(text) if lang in SHELL_LANGUAGES), None)


def without_fences(text: str) -> str:
    """The text without its fenced code blocks."""
    kept, inside, closer = [], False, None
    for line in text.splitlines():
        match = FENCE.match(line)
        if not inside and match:
            inside, closer = True, match.group(1)
        elif inside and match and match.group(1) == closer and not match.group(2):
            inside = False
        elif not inside:
            kept.append(line)
    return "\n".join(kept)


def prose(text: str) -> str:
    """The text without fenced blocks and inline code, where a link is a link."""
    return INLINE_CODE.sub("", without_fences(text))


def relative_targets(text: str) -> list[str]:
    """Every relative link or image target of a Markdown text, its anchor removed; external links,
    pure anchors and links inside code are left out."""
    body = prose(text)
    targets = INLINE_LINK.findall(body) + REFERENCE_LINK.findall(body)
    return [t.split("#", 1)[0] for t in targets if not EXTERNAL.match(t) and not t.startswith("#")]


def heading_anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """The anchors of a page's headings (a repeated heading's get -1, -2, ... as on GitHub)."""
    found, seen = set(), {}
    for heading in HEADING.findall(without_fences(text)):
        anchor = heading_anchor(INLINE_CODE.sub(lambda m: m.group(0).strip("`"), heading))
        count = seen.get(anchor, 0)
        seen[anchor] = count + 1
        found.add(anchor if count == 0 else f"{anchor}-{count}")
    return found


def broken_anchors(page: Path, text: str | None = None) -> list[str]:
    """The links of ``page`` to a Markdown page (itself included) whose anchor names no heading there."""
    text = page.read_text(encoding="utf-8") if text is None else text
    body = prose(text)
    broken = []
    for target in INLINE_LINK.findall(body) + REFERENCE_LINK.findall(body):
        if EXTERNAL.match(target) or "#" not in target:
            continue
        name, anchor = target.split("#", 1)
        linked = page if not name else page.parent / name
        if linked == page or (linked.suffix == ".md" and linked.is_file()):
            headings = anchors(text if linked == page else linked.read_text(encoding="utf-8"))
            if anchor not in headings:
                broken.append(target)
    return broken


def broken_code_citations(root: Path = ROOT) -> list[tuple[str, str, str]]:
    """(file, page, anchor) of every ``docs/<page>.md#<anchor>`` in the Python files under ``root``
    whose page is missing or has no such heading."""
    broken = []
    for folder in CODE_FOLDERS:
        for path in sorted((root / folder).rglob("*.py")):
            if path.resolve() == Path(__file__).resolve():
                continue  # this file plants broken citations on purpose
            for page, anchor in CODE_CITATION.findall(path.read_text(encoding="utf-8")):
                doc = root / "docs" / page
                if not doc.is_file() or anchor not in anchors(doc.read_text(encoding="utf-8")):
                    broken.append((path.relative_to(root).as_posix(), page, anchor))
    return broken


def broken_links(page: Path, text: str | None = None) -> list[str]:
    """The relative link targets of ``page`` that name no existing file or folder."""
    text = page.read_text(encoding="utf-8") if text is None else text
    return [t for t in relative_targets(text) if not (page.parent / t).exists()]


def cli_verbs() -> list[str]:
    """The verbs of ``phasefusion --help``, from the parser the command line builds."""
    from phasefusion.cli import build_parser  # here, so the other checks need no working package

    actions = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(actions) == 1, "the parser has one set of verbs"
    return sorted(actions[0].choices)


def verbs_missing_from(text: str, verbs) -> list[str]:
    """The verbs for which ``phasefusion <verb>`` appears nowhere in ``text``."""
    return [v for v in verbs if not re.search(rf"\bphasefusion {re.escape(v)}\b", text)]


# --- the checks, each shown to fail on a planted mistake ---------------------------------------------


def test_first_shell_block_is_read_as_ci_reads_it():
    planted = "# x\n\n```python\nprint(1)\n```\n\n```sh\nmake\n```\n\n```bash\nlater\n```\n"
    assert first_shell_block(planted) == ("sh", ["make"])
    assert first_shell_block("no code at all") is None


def test_links_are_found_outside_code_and_anchors_are_dropped(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "there.md").write_text("x", encoding="utf-8")
    planted = ("[ok](there.md#part) [gone](missing.md) ![img\nacross lines](gone.png)\n"
               "[web](https://example.org) [anchor](#top) `[code](nowhere.md)`\n"
               "```\n[fenced](nowhere.md)\n```\n[ref]: also-missing.md\n")
    assert broken_links(page, planted) == ["missing.md", "gone.png", "also-missing.md"]


def test_an_anchor_without_its_heading_is_found(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "other.md").write_text("# Other page\n\n## The `rules`, once\n\n## Part\n\n## Part\n",
                                       encoding="utf-8")
    planted = ("# Here\n\n[a](other.md#the-rules-once) [b](other.md#part-1) [c](other.md#part-2)\n"
               "[d](#here) [e](#nowhere) [f](other.md) [g](https://example.org/#x)\n")
    assert broken_anchors(page, planted) == ["other.md#part-2", "#nowhere"]


def test_a_code_citation_of_a_missing_heading_or_page_is_found(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "design.md").write_text("# Design\n\n## State model\n", encoding="utf-8")
    (tmp_path / "smoother").mkdir()
    (tmp_path / "smoother" / "graph.py").write_text(
        '"""See docs/design.md#state-model, docs/design.md#layers and docs/gone.md#x."""\n', encoding="utf-8")
    assert broken_code_citations(tmp_path) == [("smoother/graph.py", "design.md", "layers"),
                                               ("smoother/graph.py", "gone.md", "x")]


def test_a_verb_missing_from_the_reference_is_named():
    assert verbs_missing_from("phasefusion filter RUN.toml; phasefusion smoothing", ["filter", "smooth"]) == ["smooth"]


# --- the repository's documentation ------------------------------------------------------------------


def test_readme_is_at_most_8000_bytes():
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes, over {README_MAX_BYTES}: move detail to docs/"


def test_readme_first_shell_block_is_exactly_the_two_commands():
    block = first_shell_block(README.read_text(encoding="utf-8"))
    assert block is not None, "README.md has no fenced shell block"
    language, lines = block
    assert language == FIRST_BLOCK_LANGUAGE
    assert tuple(line.strip() for line in lines) == FIRST_BLOCK_COMMANDS
    assert all(line == line.strip() for line in lines), "no indentation or trailing blanks in CI's commands"


@pytest.mark.parametrize("page", doc_pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page):
    assert broken_links(page) == []


@pytest.mark.parametrize("page", doc_pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_anchor_names_a_heading(page):
    assert broken_anchors(page) == []


def test_every_docs_anchor_the_code_cites_names_a_heading():
    assert broken_code_citations() == []


@pytest.mark.parametrize("name", REQUIRED_PAGES)
def test_each_docs_page_exists_and_the_readme_links_it(name):
    assert (DOCS / name).is_file()
    assert f"docs/{name}" in relative_targets(README.read_text(encoding="utf-8"))


def test_the_cli_reference_names_every_verb():
    verbs = cli_verbs()
    assert {"demo", "filter", "smooth"} <= set(verbs)  # the parser was read, not an empty list
    assert verbs_missing_from(CLI_PAGE.read_text(encoding="utf-8"), verbs) == []


def test_the_cli_reference_and_the_simulation_page_name_every_scenario():
    from phasefusion.sim.scenarios import SCENARIOS

    assert {"paper", "realistic"} <= set(SCENARIOS)
    usage = "{" + ",".join(sorted(SCENARIOS)) + "}"
    assert usage in CLI_PAGE.read_text(encoding="utf-8"), f"docs/cli.md's simulate usage should read {usage}"
    simulation = (CLI_PAGE.parent / "simulation.md").read_text(encoding="utf-8")
    assert [name for name in SCENARIOS if f"`{name}`" not in simulation] == []
