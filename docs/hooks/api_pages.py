"""MkDocs hook: the API reference, one page per public module, found in the source tree.

The packages named in ``mkdocs.yml`` (``extra: api_packages``) are walked on disk (nothing is
imported): every module and subpackage whose name has no leading underscore gets a page
``api/<module>.md`` holding ``::: <module>``, which mkdocstrings renders from its docstrings, and
a nav entry under "API reference", grouped by top-level package. A module added, renamed or
removed changes the reference with no edit here or in the nav. A hand-written
``docs/api/<module>.md`` replaces the generated page of that module.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

SECTION = "API reference"


def public_modules(root: Path, package: str) -> list[str]:
    """Dotted names of ``package`` and its public modules and subpackages, sorted, package first."""
    base = root / package
    if not (base / "__init__.py").is_file():
        raise ValueError(f"api_packages: {package!r} is not a package under {root} (no __init__.py)")
    names = [package]
    for path in sorted(base.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if any(part.startswith("_") for part in parts[:-1]) or not (path.parent / "__init__.py").is_file():
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        elif parts[-1].startswith("_"):
            continue
        name = ".".join(parts)
        if name not in names:
            names.append(name)
    return sorted(names, key=lambda n: (n != package, n))


def _modules(config) -> dict[str, list[str]]:
    root = Path(config["config_file_path"]).parent
    packages = config["extra"].get("api_packages")
    if not packages:
        raise ValueError("mkdocs.yml: extra.api_packages must list the packages of the API reference")
    return {package: public_modules(root, package) for package in packages}


def on_config(config):
    section = [{package: [{name: f"api/{name}.md"} for name in names]} for package, names in _modules(config).items()]
    config["nav"] = [*(config["nav"] or []), {SECTION: section}]
    return config


def on_files(files, config):
    for names in _modules(config).values():
        for name in names:
            path = f"api/{name}.md"
            if files.get_file_from_path(path) is None:
                files.append(File.generated(config, path, content=f"# `{name}`\n\n::: {name}\n"))
    return files
