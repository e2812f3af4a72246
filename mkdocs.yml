site_name: jaxvm
site_description: JAX differentiable vehicle-manipulator dynamics on Lie groups, for batched learning
docs_dir: docs
site_dir: build/site
strict: true
validation:
  links:
    anchors: warn
exclude_docs: |
  hooks/

hooks:
  - docs/hooks/api_pages.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/hooks/griffe_rst.py:RstToMarkdown
            docstring_style: null
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            heading_level: 2

nav:
  - Home: index.md
  - Conventions: conventions.md
  - Subsystems:
      - Dynamics: dynamics.md
      - Marine vehicles: marine.md
      - Space and the DEM: space.md
      - Ship motion and planning: ship.md
      - Environments: envs.md
      - Training: training.md
      - Brax and SB3 trainers: faces.md
      - System identification: sysid.md
  - Results:
      - Benchmarks: measurements/benchmarks.md
      - Tasks and training: measurements/tasks.md
      - Measurement history: measurements/history.md
  - Thesis reproductions: thesis.md
  - Errata: errata.md
  - Reliability: reliability.md
  # The API reference (one page per public module of extra.api_packages) is appended to this nav
  # by docs/hooks/api_pages.py from the source tree.

extra:
  api_packages: [jaxvm, envs, training]
