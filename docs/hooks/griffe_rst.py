"""Griffe extension: the reStructuredText of jaxvm's docstrings read as Markdown on the site.

The docstrings are written for ``help()`` and Sphinx-style readers: ``:func:`name``` roles and
``text::`` before an indented literal block. mkdocstrings renders docstrings as Markdown, so the
roles become code spans (``~`` prefixes dropped) and ``::`` a colon (the indented block that follows
is already a Markdown code block). The source files are not changed.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|mod|meth|attr|data|obj|exc|const):`~?([^`]+)`")
LITERAL = re.compile(r"(?<=\S)::$", re.M)


def markdown(text: str) -> str:
    """The docstring ``text`` with rST roles as code spans and ``::`` block openers as ``:``."""
    return LITERAL.sub(":", ROLE.sub(r"`\1`", text))


class RstToMarkdown(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown(obj.docstring.value)
