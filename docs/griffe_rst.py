"""A griffe extension that shows the library's reStructuredText markup as Markdown in the API pages.

The docstrings are written for ``help()`` and Sphinx-style readers: Google-style sections (which
griffe parses) with reStructuredText inline markup. mkdocstrings renders Markdown, so three
constructs are rewritten before the docstrings are parsed (nothing is changed in the sources):

* roles, ``:class:`Policy``` or ``:func:`~mbpg.rollout.evaluate```, become cross-references to the
  object where it is documented (resolved from the docstring's scope: its class, its module and
  their imports), shown as code; a target that is not documented stays plain code, without a
  warning;
* literal blocks (a paragraph ending in ``::`` and an indented block) become fenced code;
* simple tables (columns between ``=====  =====`` rules) become fenced text, kept as laid out;

and a module constant documented by a Sphinx comment (``#: ...`` on the lines above it) gets that
comment as its docstring.

Loaded by mkdocs.yml (``extensions: [docs/griffe_rst.py:RstMarkup]``).
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|obj|exc|const):`(~?)([^`<>]+)`")
_LITERAL = re.compile(r"(``.+?``)", re.S)
_RULE = re.compile(r"^(\s*)=+(?: +=+)+\s*$")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _resolve(obj: griffe.Object, name: str) -> str:
    """The full path of ``name`` as seen from ``obj``'s docstring (``name`` itself if not found)."""
    first, _, rest = name.partition(".")
    scope: Any = obj if (obj.is_class or obj.is_module) else obj.parent
    while scope is not None:
        member = scope.members.get(first)
        if member is not None:
            path = member.target_path if member.is_alias else member.path
            return f"{path}.{rest}" if rest else path
        scope = scope.parent
    return name


def _roles(text: str, obj: griffe.Object) -> str:
    def link(match: re.Match) -> str:
        short, target = match.group(1) == "~", match.group(2).strip()
        shown = target.rsplit(".", 1)[-1] if short else target
        return f'<autoref identifier="{_resolve(obj, target)}" optional><code>{shown}</code></autoref>'

    # Not inside ``literals`` (a docstring that shows the markup itself keeps it).
    parts = _LITERAL.split(text)
    return "".join(part if i % 2 else _ROLE.sub(link, part) for i, part in enumerate(parts))


def _blocks(text: str) -> str:
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        rule = _RULE.match(line)
        if rule:  # a simple table: top rule, header, rule, rows, bottom rule
            j, rules = i + 1, 1
            while j < len(lines) and rules < 3:
                rules += bool(_RULE.match(lines[j]))
                j += 1
            if rules == 3:
                pad = rule.group(1)
                out += [f"{pad}```text", *lines[i:j], f"{pad}```"]
                i = j
                continue
        if line.rstrip().endswith("::") and i + 1 < len(lines) and not lines[i + 1].strip():
            base = _indent(line)
            j = i + 1
            while j < len(lines) and (not lines[j].strip() or _indent(lines[j]) > base):
                j += 1
            body = lines[i + 1 : j]
            while body and not body[-1].strip():
                body.pop()
            while body and not body[0].strip():
                body.pop(0)
            if any(b.strip() for b in body):
                text_before = line.rstrip()[:-2].rstrip()
                if text_before:
                    out.append(text_before + ":")
                deepest = min(_indent(b) for b in body if b.strip())
                pad = " " * base
                out += ["", f"{pad}```"]
                out += [pad + b[deepest:] if b.strip() else "" for b in body]
                out += [f"{pad}```", ""]
                i = j
                continue
        out.append(line)
        i += 1
    return "\n".join(out)


def _comment_docstring(obj: griffe.Object, loader: Any) -> griffe.Docstring | None:
    """The ``#:`` comment lines right above attribute ``obj``, as its docstring (None if none)."""
    if obj.lineno is None or obj.filepath is None:
        return None
    lines = obj.lines_collection[obj.filepath] if obj.filepath in obj.lines_collection else []
    comment: list[str] = []
    i = obj.lineno - 2  # the line above the assignment, 0-based
    while i >= 0 and lines[i].lstrip().startswith("#:"):
        comment.insert(0, lines[i].lstrip()[2:].strip())
        i -= 1
    if not comment:
        return None
    return griffe.Docstring(
        "\n".join(comment),
        lineno=i + 2,
        endlineno=obj.lineno - 1,
        parent=obj,
        parser=getattr(loader, "docstring_parser", None),
        parser_options=getattr(loader, "docstring_options", None),
    )


class RstMarkup(griffe.Extension):
    """Rewrite every docstring of a loaded package (see the module docstring)."""

    def on_package(self, *, pkg: griffe.Module, loader: Any = None, **kwargs: Any) -> None:
        stack: list[Any] = [pkg]
        while stack:
            obj = stack.pop()
            if obj.is_alias:
                continue
            if obj.is_attribute and obj.docstring is None:
                obj.docstring = _comment_docstring(obj, loader)
            if obj.docstring is not None:
                obj.docstring.value = _roles(_blocks(obj.docstring.value), obj)
            stack.extend(obj.members.values())
