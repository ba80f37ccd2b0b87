# The documentation site: `pip install -e '.[docs]' && mkdocs build --strict` (or `mkdocs serve`).
# Built offline: nothing here fetches from the network at build time (no social cards, no
# external fonts).
site_name: hexsandbox
site_description: A six-legged robot with parallel legs that learns to walk to targets through obstacles.
docs_dir: docs
strict: true

theme:
  name: material
  font: false            # the system fonts: no Google Fonts download
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - The tour: tour.md
  - Concepts:
      - The robot: concepts/robot.md
      - The toy world: concepts/toy-world.md
      - Map families: concepts/map-families.md
      - The high-level controller: concepts/hlc.md
      - The low-level controller: concepts/llc.md
      - The physics world: concepts/physics.md
  - Results:
      - Overview: results/index.md
      - The world: results/world.md
      - The leg controller: results/llc.md
      - The high-level controller: results/hlc.md
      - The physics check: results/physics.md
      - The sandbox: results/sandbox.md
  - Use it from code: python-api.md
  - The sandbox's HTTP API: sandbox-api.md
  - Commands: commands.md
  - Scale-out on Ray: ray.md
  - Development:
      - Tests and tools: development.md
      - Architecture: architecture.md
  - Python reference:
      - reference/index.md
      - hexsandbox.core: reference/core.md
      - hexsandbox.world: reference/world.md
      - hexsandbox.controllers: reference/controllers.md
      - hexsandbox.env: reference/env.md
      - hexsandbox.evaluation: reference/evaluation.md
      - hexsandbox.learning.config: reference/learning.md
      - hexsandbox.physics: reference/physics.md
  - Changelog: changelog.md

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            # The docstrings are prose with reST-style ``code``, not Google/NumPy sections.
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

exclude_docs: |
  hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.tabbed:
      alternate_style: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
