"""MkDocs hook: one API-reference page per module, generated from the nav.

Every nav entry ``api/<module>.md`` (for example ``api/jaxvm.dynamics.md``) that has no file in
``docs/`` becomes a page holding ``::: <module>``, which mkdocstrings renders from the module's
docstrings. Renaming or adding a module is one line of ``mkdocs.yml``'s nav.
"""

from __future__ import annotations

from mkdocs.structure.files import File

PREFIX = "api/"


def _nav_paths(nav):
    """Every page path in a nav tree (lists of strings and one-key dicts)."""
    if isinstance(nav, str):
        yield nav
    elif isinstance(nav, list):
        for item in nav:
            yield from _nav_paths(item)
    elif isinstance(nav, dict):
        for value in nav.values():
            yield from _nav_paths(value)


def on_files(files, config):
    for path in _nav_paths(config["nav"] or []):
        if path.startswith(PREFIX) and path.endswith(".md") and files.get_file_from_path(path) is None:
            module = path[len(PREFIX):-len(".md")]
            files.append(File.generated(config, path, content=f"# `{module}`\n\n::: {module}\n"))
    return files
