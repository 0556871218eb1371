"""The site's generated pages: the API reference, the errors, the study-file schema, the tutorials.

A MkDocs hook (``hooks:`` in mkdocs.yml). :func:`generated` gives each page's text (or, for a
notebook, its file) from the package itself, so that none is a hand-kept copy:

- ``api/*.md``: one page per layer, listing the names its ``__init__.pyi`` exports for
  mkdocstrings to render from their docstrings, and an index of the top-level names.
- ``errors.md``: the exception hierarchy of :mod:`adaptive_ctrl.exceptions`, each class from its
  docstring.
- ``schema.md``: the study file's JSON Schema (``adaptive-ctrl schema``), section by section.
- ``notebooks/*.ipynb``: the notebooks, rendered (not run) by mkdocs-jupyter.

Only :func:`on_files` needs MkDocs; the rest is plain Python, for the tests.
"""

from __future__ import annotations

import ast
import inspect
import json
import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "adaptive_ctrl"
LAYERS = ("model", "control", "sim", "studies", "viz")
LAYER_TITLES = {
    "model": "Model",
    "control": "Control",
    "sim": "Simulation",
    "studies": "Studies",
    "viz": "Visualisation",
}


# ---------------------------------------------------------------------------------------------
# API reference
# ---------------------------------------------------------------------------------------------


def exports(stub: Path) -> list[tuple[str, str]]:
    """The ``(module, name)`` pairs a package's ``__init__.pyi`` re-exports, in its order."""
    found = []
    for node in ast.parse(stub.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                found.append((node.module or "", alias.asname or alias.name))
    return found


def api_layer_page(layer: str) -> str:
    """The page of one layer: its docstring, every name its stub exports, its modules' docstrings.

    The modules' docstrings (the layouts, the conventions that the classes' docstrings refer to
    as "the module docstring") follow the names, without their members.
    """
    exported = exports(PACKAGE / layer / "__init__.pyi")
    names = [name for _, name in exported]
    members = "\n".join(f"        - {name}" for name in names)
    files = sorted(p.stem for p in (PACKAGE / layer).glob("*.py") if not p.stem.startswith("_"))
    by_stub = list(dict.fromkeys(module for module, _ in exported))
    modules = [m for m in by_stub if m in files] + [m for m in files if m not in by_stub]
    sections = [
        f"::: adaptive_ctrl.{layer}.{module}\n"
        "    options:\n"
        "      show_root_heading: true\n"
        "      show_root_full_path: true\n"
        "      heading_level: 3\n"
        "      members: false\n"
        for module in modules
        if module not in names  # a module the layer exports is rendered with its members
    ]
    return "\n".join(
        [
            f"# adaptive_ctrl.{layer}\n",
            f"::: adaptive_ctrl.{layer}\n"
            "    options:\n"
            "      show_root_heading: false\n"
            "      members:\n"
            f"{members}\n",
            f"## The modules of adaptive_ctrl.{layer}\n",
            *sections,
        ]
    )


def api_index_page() -> str:
    """The top level: its docstring and where each of its names is documented."""
    by_layer: dict[str, list[str]] = {}
    for module, name in exports(PACKAGE / "__init__.pyi"):
        by_layer.setdefault(module, []).append(name)
    lines = [
        "# adaptive_ctrl",
        "",
        "::: adaptive_ctrl",
        "    options:",
        "      show_root_heading: false",
        "      members: false",
        "",
        "## The names of `import adaptive_ctrl as ac`",
        "",
        "| from | names |",
        "| --- | --- |",
    ]
    for module, names in by_layer.items():
        page = "../errors.md" if module == "exceptions" else f"{module}.md"
        links = ", ".join(f"[`{n}`][adaptive_ctrl.{module}.{n}]" for n in names)
        lines.append(f"| [`adaptive_ctrl.{module}`]({page}) | {links} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


def _exception_classes() -> list[type[BaseException]]:
    from adaptive_ctrl import exceptions

    return [
        cls
        for _, cls in inspect.getmembers(exceptions, inspect.isclass)
        if cls.__module__ == exceptions.__name__ and issubclass(cls, BaseException | Warning)
    ]


def errors_page() -> str:
    """Every exception class of the package, as a tree of its bases, then from its docstring."""
    classes = _exception_classes()
    ours = set(classes)
    order: list[type[BaseException]] = []
    tree: list[str] = []

    def visit(cls: type[BaseException], depth: int) -> None:
        order.append(cls)
        builtins = [b.__name__ for b in cls.__bases__ if b not in ours]
        also = f" (a `{'`, `'.join(builtins)}`)" if builtins else ""
        tree.append(f"{'    ' * depth}- [`{cls.__name__}`][{cls.__module__}.{cls.__name__}]{also}")
        for sub in classes:
            if cls in sub.__bases__ and sub not in order:
                visit(sub, depth + 1)

    for cls in classes:
        if not any(b in ours for b in cls.__bases__):
            visit(cls, 0)
    members = "\n".join(f"        - {cls.__name__}" for cls in order)
    intro = (
        "Every class of `adaptive_ctrl.exceptions`, under its bases (a builtin base in "
        "parentheses), then each with its docstring. "
        "[Errors and exit statuses](guide/errors.md) says when each is raised."
    )
    rendered = (
        "::: adaptive_ctrl.exceptions\n"
        "    options:\n"
        "      show_root_heading: false\n"
        "      show_bases: true\n"
        "      members:\n"
        f"{members}\n"
    )
    return "\n\n".join(["# Errors", intro, "\n".join(tree), rendered])


# ---------------------------------------------------------------------------------------------
# Study-file schema
# ---------------------------------------------------------------------------------------------


def schema_text() -> str:
    """What ``adaptive-ctrl schema`` prints."""
    from adaptive_ctrl.studies import study_json_schema

    return json.dumps(study_json_schema(), indent=2)


def _type_text(node: dict[str, Any]) -> str:
    """A JSON Schema node in a few words, a section it refers to as a link."""
    if "$ref" in node:
        name = node["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{name.lower()})"
    if "const" in node:
        return f"`{json.dumps(node['const'])}`"
    if "enum" in node:
        return " or ".join(f"`{json.dumps(v)}`" for v in node["enum"])
    for key in ("oneOf", "anyOf"):
        if key in node:
            return " or ".join(_type_text(option) for option in node[key])
    kind = node.get("type", "any")
    if kind == "array":
        items = node.get("items")
        if isinstance(items, dict):
            text = f"array of {_type_text(items)}"
        elif "prefixItems" in node:
            text = "[" + ", ".join(_type_text(i) for i in node["prefixItems"]) + "]"
        else:
            text = "array"
        sizes = [node.get("minItems"), node.get("maxItems")]
        if sizes[0] is not None and sizes[0] == sizes[1]:
            text += f" ({sizes[0]} items)"
        elif sizes[0]:
            text += f" (at least {sizes[0]})"
        return text
    if kind == "object" and "additionalProperties" in node:
        extra = node["additionalProperties"]
        if isinstance(extra, dict):
            return f"table of {_type_text(extra)}"
    bounds = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}
    limits = [f"{sign} {node[key]}" for key, sign in bounds.items() if key in node]
    text = kind if isinstance(kind, str) else " or ".join(kind)
    return f"{text} {', '.join(limits)}" if limits else text


#: A Sphinx role of a docstring (``:class:`~adaptive_ctrl.sim.Result```): its target.
ROLE = re.compile(r":[a-z]+:`(~?)([^`]+)`")


def _markdown(text: str) -> str:
    """Docstring text for a Markdown table cell.

    No line breaks, no brackets read as links, a Sphinx role as code (its last name after ``~``).
    """
    text = ROLE.sub(lambda m: f"`{m[2].rsplit('.', 1)[-1] if m[1] else m[2]}`", text)
    return " ".join(text.split()).replace("[", "\\[").replace("|", "\\|")


def _described(description: str) -> tuple[str, dict[str, str]]:
    """A model's docstring, as pydantic puts it in the schema: its text, and its attributes.

    The ``Attributes:`` section (Google style) gives each key's description; one entry may
    describe several keys (``urdf, damping: ...``).
    """
    text, _, attributes = description.partition("Attributes:")
    keys: dict[str, str] = {}
    names: list[str] = []
    for line in attributes.splitlines():
        head, sep, rest = line.strip().partition(": ")
        if sep and line.startswith("    ") and not line.startswith("     "):
            names = [name.strip() for name in head.split(",")]
            for name in names:
                keys[name] = rest
        elif names and line.strip():
            for name in names:
                keys[name] += " " + line.strip()
    return text.strip(), keys


def _keys_table(node: dict[str, Any], keys: dict[str, str]) -> list[str]:
    properties = node.get("properties", {})
    if not properties:
        return []
    required = set(node.get("required", ()))
    rows = ["| key | value | default | meaning |", "| --- | --- | --- | --- |"]
    for key, sub in properties.items():
        default = "(required)" if key in required else ""
        if "default" in sub:
            default = f"`{json.dumps(sub['default'])}`"
        value = _type_text(sub).replace("|", "\\|")
        meaning = _markdown(sub.get("description") or keys.get(key, ""))
        rows.append(f"| `{key}` | {value} | {default} | {meaning} |")
    return rows


def schema_page(text: str | None = None) -> str:
    """The schema, section by section, then whole as ``adaptive-ctrl schema`` prints it."""
    text = schema_text() if text is None else text
    schema = json.loads(text)
    lines = [
        "# Study-file schema",
        "",
        "A study file (TOML, see `studies/*.toml`) is the whole description of one run. Its "
        "JSON Schema, below, is generated from the package's validation models, the ones "
        "`adaptive-ctrl run` checks a file with. Save it with "
        "`adaptive-ctrl schema > study.schema.json` and put `#:schema ./study.schema.json` on "
        "the first line of a study: taplo (VS Code's Even Better TOML) then completes its keys "
        "and checks its values. A section with kinds (actuator, controller, trajectory, plant) "
        "is told apart by its `kind` key.",
        "",
        "## The top level",
        "",
        _markdown(schema.get("description", "")),
        "",
        *_keys_table(schema, {}),
    ]
    for name, node in schema.get("$defs", {}).items():
        about, keys = _described(node.get("description", ""))
        lines += ["", f"## {name}", ""]
        if about:
            lines += [_markdown(about), ""]
        lines += _keys_table(node, keys) or [f"Value: {_type_text(node)}."]
    lines += [
        "",
        "## The whole schema",
        "",
        "What `adaptive-ctrl schema` prints:",
        "",
        "```json",
        text,
        "```",
    ]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# The pages
# ---------------------------------------------------------------------------------------------


def notebooks() -> dict[str, Path]:
    """The tutorials: each notebook of ``notebooks/`` by its page in the site (the same path)."""
    return {f"notebooks/{p.name}": p for p in sorted((ROOT / "notebooks").glob("*.ipynb"))}


def generated() -> dict[str, str | Path]:
    """Every generated page by its path in the site: its Markdown, or the notebook it renders."""
    pages: dict[str, str | Path] = {"api/index.md": api_index_page()}
    pages.update({f"api/{layer}.md": api_layer_page(layer) for layer in LAYERS})
    pages["errors.md"] = errors_page()
    pages["schema.md"] = schema_page()
    pages.update(notebooks())
    return pages


def on_files(files: Any, config: Any) -> Any:
    """Add the generated pages before mkdocs-jupyter and mkdocstrings see the files."""
    from mkdocs.structure.files import File

    for uri, page in generated().items():
        if isinstance(page, Path):  # a file of the repository (mkdocs-jupyter reads it as one)
            root = str(page.parents[uri.count("/")])
            files.append(File(uri, root, config.site_dir, config.use_directory_urls))
        else:
            files.append(File.generated(config, uri, content=page))
    return files


try:  # run before the plugins' own on_files (mkdocs-jupyter turns notebooks into pages there)
    from mkdocs.plugins import event_priority

    on_files = event_priority(100)(on_files)
except ImportError:  # the tests import this file without MkDocs
    pass
