"""The theory document: every citation of it in the package names a section it has."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THEORY = ROOT / "docs" / "theory.md"
CITATION = re.compile(r"docs/theory\.md,?\s+(?:#\s*)?sections?\s+(\d+)(?:\s+(?:and|to)\s+(\d+))?")
SOURCES = ("adaptive_ctrl", "tests", "studies", "notebooks", "benchmarks")
SUFFIXES = {".py", ".pyi", ".toml", ".ipynb", ".md"}


def _sections() -> set[int]:
    return {int(m) for m in re.findall(r"^## (\d+)\. ", THEORY.read_text(), flags=re.M)}


def _citations() -> list[tuple[str, int]]:
    found = []
    for folder in SOURCES:
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix not in SUFFIXES or "__pycache__" in path.parts:
                continue
            text = path.read_text(encoding="utf-8")
            for match in CITATION.finditer(text):
                for group in match.groups():
                    if group is not None:
                        found.append((str(path.relative_to(ROOT)), int(group)))
    return found


def test_sections_are_numbered_in_order() -> None:
    numbers = [int(m) for m in re.findall(r"^## (\d+)\. ", THEORY.read_text(), flags=re.M)]
    assert numbers == list(range(1, len(numbers) + 1))


def test_every_citation_names_an_existing_section() -> None:
    citations = _citations()
    assert len(citations) >= 20  # the controllers, the model and the Lyapunov terms cite it
    sections = _sections()
    missing = [(path, n) for path, n in citations if n not in sections]
    assert not missing, f"citations of sections docs/theory.md does not have: {missing}"


def test_the_package_cites_no_document_outside_the_repository() -> None:
    stale = []
    for folder in SOURCES:
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix not in SUFFIXES or "__pycache__" in path.parts:
                continue
            if path == Path(__file__).resolve():
                continue
            text = path.read_text(encoding="utf-8")
            if re.search(r"design note|derivation\.md|\.\./shared", text):
                stale.append(str(path.relative_to(ROOT)))
    assert not stale, f"cite docs/theory.md instead in {stale}"


def test_paper_equation_numbers_exist() -> None:
    # The paper numbers its equations (1) to (51); a cited number outside that range is a typo.
    numbers = {int(n) for n in re.findall(r"(?<![\w)])\((\d{1,3})\)", THEORY.read_text())}
    assert numbers, "docs/theory.md cites no equation of the paper"
    assert max(numbers) <= 51 and min(numbers) >= 1


def test_readme_points_to_the_theory() -> None:
    assert "docs/theory.md" in (ROOT / "README.md").read_text()
