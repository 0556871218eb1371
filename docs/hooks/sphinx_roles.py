"""A griffe extension: the docstrings' Sphinx roles as mkdocstrings cross-references.

The package's docstrings name other objects as Sphinx does (:class:`Result`,
:meth:`~adaptive_ctrl.sim.Result.save`). Before mkdocstrings renders a docstring, each role
becomes an autorefs link to the object it names, resolved as Python would from the docstring's
scope: a link where that object is rendered in the site, plain code where it is not (a private
helper) or of another library. A role that names nothing the package has is a warning, which
``mkdocs build --strict`` turns into an error. A citation of the theory page
(``docs/theory.md, section 5``) becomes a link to that section, and reStructuredText's
``.. math::`` and ``text::`` markers go (the block after them stays a code block).
"""

from __future__ import annotations

import html
import logging
import re
from pathlib import Path
from typing import Any

from griffe import Extension, Module, Object
from markdown.extensions.toc import slugify

ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|attr|data|exc|obj):`(!?)(~?)([^`<>]+)`")
#: A citation of the theory page (``docs/theory.md, section 5``), as tests/test_docs.py reads it.
CITATION = re.compile(r"docs/theory\.md,?\s+(?:#\s*)?sections?\s+(\d+)(?:\s+(?:and|to)\s+\d+)?")
#: reStructuredText's literal-block markers: ``.. math::`` on its own line, ``text::`` at a line's
#: end. The indented block after either stays a code block in Markdown.
MATH_DIRECTIVE = re.compile(r"^[ \t]*\.\. math::[ \t]*\n", flags=re.M)
LITERAL_MARKER = re.compile(r"(\S)::[ \t]*$", flags=re.M)
THEORY = Path(__file__).resolve().parents[1] / "theory.md"
_log = logging.getLogger("mkdocs.plugins.adaptive_ctrl.sphinx_roles")


def _exists(obj: Object, path: str) -> bool:
    """Whether ``path`` names an object griffe loaded (a class's inherited member included)."""
    parent, _, name = path.rpartition(".")
    try:
        obj.modules_collection.get_member(path)
    except Exception:  # KeyError, or griffe's error for an alias of an unloaded library
        try:
            owner = obj.modules_collection.get_member(parent)
            return bool(owner.is_class and name in owner.all_members)
        except Exception:
            return False
    return True


def _resolve(obj: Object, target: str) -> str | None:
    """The full path of ``target`` seen from ``obj``'s scope, or ``None``."""
    first, _, rest = target.partition(".")
    candidates = [target]
    try:
        head = obj.resolve(first)
        candidates.insert(0, f"{head}.{rest}" if rest else head)
    except Exception:  # griffe's NameResolutionError, or an alias it cannot follow
        pass
    scope: Object | None = obj
    while scope is not None:  # a name of a class's or a module's member, written from inside it
        candidates.append(f"{scope.path}.{target}")
        scope = scope.parent
    return next((path for path in candidates if _exists(obj, path)), None)


def _external(target: str) -> bool:
    """Whether ``target`` is a module path of another library (``matplotlib.figure.Figure``)."""
    first, dot, _ = target.partition(".")
    return bool(dot) and first.islower() and first != "adaptive_ctrl"


def _sections() -> dict[str, str]:
    """The anchor of each numbered section of the theory page, by its number."""
    headings = re.findall(r"^## ((\d+)\. .*)$", THEORY.read_text(encoding="utf-8"), flags=re.M)
    return {number: slugify(title, "-") for title, number in headings}


def _rewrite(obj: Object, sections: dict[str, str]) -> None:
    docstring = obj.docstring
    if docstring is None:
        return

    def cite(match: re.Match[str]) -> str:
        anchor = sections.get(match.group(1))
        if anchor is None:  # tests/test_docs.py names it
            return match.group(0)
        return f'<autoref identifier="{anchor}">{match.group(0)}</autoref>'

    def replace(match: re.Match[str]) -> str:
        role, no_link, short, target = match.groups()
        title = target.rsplit(".", 1)[-1] if short else target
        if role in ("func", "meth"):
            title += "()"
        code = f"<code>{html.escape(title)}</code>"
        if no_link:
            return code
        path = _resolve(obj, target)
        if path is None:
            if not _external(target):
                _log.warning(
                    "%s:%s: %s names nothing that %s can see",
                    obj.relative_filepath,
                    docstring.lineno,
                    match.group(0),
                    obj.path,
                )
            return code
        return f'<autoref identifier="{path}" optional>{code}</autoref>'

    text = LITERAL_MARKER.sub(r"\1:", MATH_DIRECTIVE.sub("", docstring.value))
    docstring.value = CITATION.sub(cite, ROLE.sub(replace, text))


class SphinxRoles(Extension):
    """Rewrite the Sphinx roles of every docstring of a package once it is loaded."""

    def on_package(self, *, pkg: Module, **kwargs: Any) -> None:
        """Walk the package's own objects (not the names it imports)."""
        sections = _sections()
        stack: list[Object] = [pkg]
        while stack:
            obj = stack.pop()
            _rewrite(obj, sections)
            stack.extend(m for m in obj.members.values() if not m.is_alias)  # type: ignore[misc]
