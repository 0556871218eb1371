"""The documentation site: every page of its nav is there, and the generated ones are right.

The site itself is built by `make docs`, which `make test` runs: a build warning fails it.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from adaptive_ctrl.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
CONFIG = yaml.safe_load((ROOT / "mkdocs.yml").read_text())


def _load_pages() -> Any:
    spec = importlib.util.spec_from_file_location("site_pages", DOCS / "hooks" / "pages.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


pages = _load_pages()


@pytest.fixture(scope="module")
def generated() -> dict[str, str | Path]:
    return pages.generated()


def _nav_paths(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, list):
        return [p for item in node for p in _nav_paths(item)]
    if isinstance(node, dict):
        return [p for value in node.values() for p in _nav_paths(value)]
    raise AssertionError(f"unexpected nav entry {node!r}")


def test_every_page_of_the_nav_exists(generated):
    paths = _nav_paths(CONFIG["nav"])
    missing = [p for p in paths if not (DOCS / p).is_file() and p not in generated]
    assert not missing, f"nav pages that neither docs/ nor the hook has: {missing}"
    assert len(paths) == len(set(paths))


def test_every_generated_page_and_notebook_is_in_the_nav(generated):
    paths = set(_nav_paths(CONFIG["nav"]))
    assert sorted(set(generated) - paths) == []
    notebooks = {f"notebooks/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")}
    assert len(notebooks) >= 6 and notebooks <= paths
    assert {"index.md", "theory.md"} <= paths


def test_the_schema_page_holds_what_adaptive_ctrl_schema_prints(generated, capsys):
    assert main(["schema"]) == 0
    printed = capsys.readouterr().out
    page = generated["schema.md"]
    (block,) = re.findall(r"```json\n(.*?)\n```", page, flags=re.DOTALL)
    assert block == printed.rstrip("\n")
    schema = json.loads(printed)
    headings = set(re.findall(r"^## (\S+)$", page, flags=re.M))
    assert set(schema["$defs"]) <= headings  # every section has its table
    for key in schema["properties"]:
        assert f"| `{key}` |" in page


def test_the_schema_page_describes_keys_from_the_models_docstrings(generated):
    page = generated["schema.md"]
    section = page.split("\n## OutputsSpec\n", 1)[1].split("\n## ", 1)[0]
    (row,) = [line for line in section.splitlines() if line.startswith("| `windows` |")]
    assert "metric windows \\[\\[t0, t1], ...] \\[s]" in row  # an escaped bracket is no link


def test_the_errors_page_has_every_exception_class_under_its_base(generated):
    tree = ast.parse((ROOT / "adaptive_ctrl" / "exceptions.py").read_text())
    bases = {
        node.name: [b.id for b in node.bases if isinstance(b, ast.Name)]
        for node in tree.body
        if isinstance(node, ast.ClassDef)
    }
    page = generated["errors.md"]
    assert len(bases) >= 20
    listed = re.findall(r"^( *)- \[`(\w+)`\]\[adaptive_ctrl\.exceptions\.\2\]", page, flags=re.M)
    assert sorted(name for _, name in listed) == sorted(bases)
    for i, (indent, name) in enumerate(listed):  # each under its base of the package, if any
        above = [n for ind, n in listed[:i] if len(ind) < len(indent)]
        ours = [b for b in bases[name] if b in bases]
        assert (above[-1:] if indent else []) == ours[:1], name
    members = page.split("::: adaptive_ctrl.exceptions", 1)[1]
    rendered = re.findall(r"^        - (\w+)$", members, flags=re.M)
    assert sorted(rendered) == sorted(bases)  # each rendered from its docstring


def test_each_layer_page_renders_every_name_its_stub_exports(generated):
    for layer in pages.LAYERS:
        stub = (ROOT / "adaptive_ctrl" / layer / "__init__.pyi").read_text()
        names = re.findall(r"\b(\w+) as \1\b", stub)
        assert names
        page = generated[f"api/{layer}.md"]
        assert page.startswith(f"# adaptive_ctrl.{layer}\n\n::: adaptive_ctrl.{layer}\n")
        assert re.findall(r"^        - (\w+)$", page, flags=re.M) == names


def test_the_home_page_gives_the_readmes_quick_start():
    def block(text: str) -> str:
        return text.split("## Quick start", 1)[1].split("```sh\n", 1)[1].split("```", 1)[0]

    assert block((DOCS / "index.md").read_text()) == block((ROOT / "README.md").read_text())


def test_the_readme_points_to_the_site():
    head = (ROOT / "README.md").read_text().split("## Quick start", 1)[0]
    assert "make docs" in head and "site/index.html" in head


def test_every_guide_page_is_in_the_nav_and_the_readme_points_to_it():
    """The guide holds the README's topics: each page is in the nav and linked from the README."""
    guide = sorted(p.relative_to(DOCS).as_posix() for p in (DOCS / "guide").glob("*.md"))
    assert len(guide) >= 10
    assert set(guide) <= set(_nav_paths(CONFIG["nav"]))
    readme = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", readme)
    assert {f"docs/{p}" for p in guide} <= set(links)
    missing = [p for p in links if "://" not in p and not (ROOT / p).is_file()]
    assert missing == [], f"README links to files that are not there: {missing}"


def test_the_readme_is_what_a_newcomer_reads_first():
    """The README is the introduction, the quick start and pointers: the rest is in the guide."""
    readme = (ROOT / "README.md").read_text()
    assert len(readme.encode()) < 8 * 1024
    assert re.findall(r"^## (.+)$", readme, flags=re.M) == ["Quick start", "What is where"]
