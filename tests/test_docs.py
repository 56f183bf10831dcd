"""The docs fit in an afternoon: word caps, short prose lines, and README's figures given in docs/results.md."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CAPS = {"docs/results.md": 6000, "docs/method.md": 5000}
NUMBER = re.compile(r"(?<![\w.])\d+\.\d+(?![\w.])|\d+(?:\.\d+)?%")  # decimals and percentages: the figures


def prose_lines(path: Path):
    """(number, line) of the prose: not a table row, not inside a fenced code block."""
    fenced = False
    for k, line in enumerate(path.read_text().splitlines(), 1):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and not line.lstrip().startswith("|"):
            yield k, line


@pytest.mark.parametrize("rel,cap", sorted(CAPS.items()))
def test_a_doc_stays_under_its_word_cap(rel, cap):
    words = len((ROOT / rel).read_text().split())
    assert words <= cap, f"{rel}: {words} words, cap {cap}"


@pytest.mark.parametrize("rel", ["README.md", "docs/results.md", "docs/method.md"])
def test_no_line_of_prose_over_300_characters(rel):
    long = [(k, len(line)) for k, line in prose_lines(ROOT / rel) if len(line) > 300]
    assert long == [], f"{rel}: lines (number, length) over 300 characters: {long}"


def test_every_figure_of_the_readme_results_is_in_the_results_doc():
    """Each decimal and percentage of README's "Results" section appears, the same digits, in docs/results.md."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Results", 1)[1].split("\n## ", 1)[0]
    section = re.sub(r"`[^`]*`", "", section)  # commands and paths carry no figures
    results = set(NUMBER.findall((ROOT / "docs" / "results.md").read_text()))
    missing = sorted(set(NUMBER.findall(section)) - results)
    assert missing == [], f"README figures not in docs/results.md: {missing}"
