"""The project cites only what it holds: no file outside the repository, and every "AC §n" citation names a
section of docs/authors-code.md that exists.

Scanned: every text file under pemj/, tests/, docs/, mjcf/ and configs/, README.md and pyproject.toml (binary
files, those holding a NUL byte, are skipped). This file is left out: it has to spell the patterns it forbids.
"""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
AUTHORS_CODE = REPO / "docs" / "authors-code.md"
SCANNED = ("pemj", "tests", "docs", "mjcf", "configs", "README.md", "pyproject.toml")
"""Folders and files, relative to the repository root, whose text is checked."""

OUTSIDE = {
    r"\bOC §": "cites the old external description of the authors' code; cite docs/authors-code.md as \"AC §n\"",
    r"\.\./shared\b": "points outside the repository",
    r"\bshared/(?:docs|paper)/": "points to the workspace's shared folder, outside the repository",
    r"/work/": "is an absolute path of one machine",
    r"original-code\.md": "names a file outside the repository; cite docs/authors-code.md instead",
    r"tracking-emotions-epirob2020\.tex": "names the paper's source file, outside the repository; cite \"paper §n\"",
}
"""Forbidden pattern → why."""

NUMBER = r"\d+(?:\.\d+)?"
RANGE = rf"({NUMBER})(?:\s*[–-]\s*({NUMBER}))?"
CITATION = re.compile(rf"(?:\bAC|authors-code\.md) §{RANGE}((?:,\s*§{NUMBER}(?:\s*[–-]\s*{NUMBER})?)*)")
"""An authors-code citation: "AC §6.5", "AC §6.3–6.5", "AC §5.2, §5.3", "docs/authors-code.md §6.7"."""
INTERNAL = re.compile(rf"§{RANGE}")
"""A cross-reference inside docs/authors-code.md itself: "§6.5", "§2–8"."""
PAPER = re.compile(rf"\bpaper §{NUMBER}(?:\s*[–-]\s*{NUMBER})?")
"""A citation of the paper's own sections."""
PLACEHOLDER = re.compile(r"§n(?:\.m)?\b")
"""The notation itself, as the docs explain it ("AC §n")."""
HEADING = re.compile(rf"^#{{2,3}} ({NUMBER})\.? ", re.MULTILINE)
ANCHORED_HEADING = re.compile(rf'^<a id="ac-({NUMBER})"></a>\n#{{2,3}} ({NUMBER})\.? ', re.MULTILINE)


def scanned_files() -> list[Path]:
    """Text files under :data:`SCANNED`, without caches, binaries and this file."""
    paths = []
    for name in SCANNED:
        root = REPO / name
        candidates = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for path in candidates:
            if "__pycache__" in path.parts or path.resolve() == Path(__file__).resolve():
                continue
            if b"\0" in path.read_bytes():
                continue
            paths.append(path)
    return paths


def _key(number: str) -> tuple[int, ...]:
    return tuple(int(part) for part in number.split("."))


def authors_code_sections(text: str) -> set[str]:
    """Section numbers of the headings ("## 6. …", "### 6.5 …") of docs/authors-code.md."""
    return set(HEADING.findall(text))


def outside_problems(text: str) -> list[str]:
    """'line N: why' for every forbidden pattern in ``text``."""
    problems = []
    for number, line in enumerate(text.splitlines(), 1):
        for pattern, why in OUTSIDE.items():
            if re.search(pattern, line):
                problems.append(f"line {number}: {why}: {line.strip()}")
    return problems


def _range_problem(start: str, end: str | None, sections: set[str]) -> str | None:
    for number in (start, end):
        if number is not None and number not in sections:
            return f"§{number} is not a section of docs/authors-code.md"
    if end is not None and _key(start) >= _key(end):
        return f"range §{start}–{end} does not run forwards"
    return None


def citation_problems(text: str, sections: set[str], internal: bool = False) -> list[str]:
    """'line N: why' for each citation in ``text`` that names no section in ``sections``, and for each "§"
    that is not a citation of docs/authors-code.md or of the paper. ``internal``: ``text`` is
    docs/authors-code.md itself, whose cross-references are bare ("§6.5")."""
    problems = []
    pattern = INTERNAL if internal else CITATION
    for number, line in enumerate(text.splitlines(), 1):
        rest = PLACEHOLDER.sub("", PAPER.sub("", line))
        for match in pattern.finditer(rest):
            ranges = [(match.group(1), match.group(2))]
            if not internal and match.group(3):
                ranges += INTERNAL.findall(match.group(3))
            for start, end in ranges:
                problem = _range_problem(start, end or None, sections)
                if problem:
                    problems.append(f"line {number}: {problem}: {line.strip()}")
        if "§" in pattern.sub("", rest):
            problems.append(f"line {number}: a \"§\" that is neither \"AC §n\" (docs/authors-code.md) nor "
                            f"\"paper §n\": {line.strip()}")
    return problems


def test_the_checks_catch_what_they_should():
    sections = {"6", "6.3", "6.4", "6.5"}
    assert citation_problems("σ (AC §6.5), B (AC §6.3–6.5), both (AC §6.4, §6.5); paper §2.5–2.7", sections) == []
    assert citation_problems('"AC §n" means section n', sections) == []
    assert len(citation_problems("σ (AC §6.9)", sections)) == 1
    assert len(citation_problems("σ (AC §6.5, §7)", sections)) == 1
    assert len(citation_problems("backwards (AC §6.5–6.3)", sections)) == 1
    assert len(citation_problems("bare (§6.5)", sections)) == 1
    assert citation_problems("see §6.4 and §6.3–6.5", sections, internal=True) == []
    assert len(citation_problems("see §8", sections, internal=True)) == 1
    assert len(outside_problems("(OC §5.5)")) == 1
    assert len(outside_problems("see ../shared/x and shared/docs/y")) == 2
    assert outside_problems("tmp_path / 'shared'; a shared CPU") == []


def test_authors_code_sections_are_numbered_and_anchored():
    text = AUTHORS_CODE.read_text(encoding="utf-8")
    numbers = HEADING.findall(text)
    assert len(numbers) > 20, "docs/authors-code.md has lost its numbered sections"
    assert len(numbers) == len(set(numbers)), "a section number is used twice"
    for number in numbers:
        parent = number.rsplit(".", 1)[0]
        assert parent in numbers, f"§{number} has no parent section §{parent}"
    anchored = ANCHORED_HEADING.findall(text)
    assert [heading for _, heading in anchored] == numbers, "every section heading needs its anchor line"
    assert all(anchor == heading for anchor, heading in anchored), "an anchor id names another section"


@pytest.mark.parametrize("path", scanned_files(), ids=lambda path: str(path.relative_to(REPO)))
def test_nothing_cites_a_file_outside_the_repository(path):
    problems = outside_problems(path.read_text(encoding="utf-8"))
    assert not problems, f"{path.relative_to(REPO)}:\n" + "\n".join(problems)


def test_every_citation_names_a_section_of_authors_code():
    sections = authors_code_sections(AUTHORS_CODE.read_text(encoding="utf-8"))
    problems, citations = [], 0
    for path in scanned_files():
        text = path.read_text(encoding="utf-8")
        internal = path == AUTHORS_CODE
        citations += len((INTERNAL if internal else CITATION).findall(text))
        problems += [f"{path.relative_to(REPO)}: {problem}" for problem in citation_problems(text, sections, internal)]
    assert not problems, "\n".join(problems)
    assert citations > 100, f"only {citations} citations found: is the scan looking in the right place?"


def test_the_readmes_time_figures_are_those_of_their_single_source():
    """The README's first-run paragraph quotes pemj/common/speed_figures.py, which the plan reads too: each phrase is
    there, and none of the figures it once contradicted itself with."""
    from pemj.common import speed_figures
    from pemj.cli.plan import ITERATION_S, OFFLINE_UPDATE_S, SCAN_FRAMES_PER_S

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    paragraph = " ".join(readme.split("**What the first run does, and how long it takes.**")[1]
                         .split("**A smoke test.**")[0].split())
    for what, phrase in speed_figures.readme_phrases().items():
        assert phrase in paragraph, f"the README's {what} figure is not {phrase!r}"
    for stale in ("35–52 s", "5.4 min", "half a minute", "4 min 57 s", "1 min 23 s"):
        assert stale not in paragraph
    assert SCAN_FRAMES_PER_S == speed_figures.SCAN_FRAMES / speed_figures.SCAN_S
    assert (ITERATION_S, OFFLINE_UPDATE_S) == (speed_figures.ITERATION_S, speed_figures.OFFLINE_UPDATE_S)
