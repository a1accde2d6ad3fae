site_name: PaperBot cell controller
site_description: A behaviour-tree controller for a robot cell that designs paper tools by trial and error
docs_dir: docs
strict: true
exclude_docs: |
  hooks/
  results/*/table.md

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

hooks:
  - docs/hooks/cli_reference.py
  - docs/hooks/bench_tables.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 3
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Using it:
      - Running overnight: overnight.md
      - Watching from a browser: watching-from-a-browser.md
      - Debugging tick by tick: debugging.md
      - Editing a tree: editing-a-tree.md
      - A run and its directory: run-directory.md
      - Commands and options: commands.md
  - Cells:
      - Cells and devices: cells.md
      - Running on a real cell: real-cell.md
      - Adding a device or a skill: plugins.md
      - Several cells on one study: study.md
      - The simulated cell: simulated-cell.md
  - Strategies and results:
      - Choosing a strategy: strategies.md
      - Results on the simulated cell: results-cell.md
      - Results on test functions: results-functions.md
      - Benchmarks: benchmarks.md
  - Architecture:
      - Layers and reading order: architecture/index.md
      - Rules that keep a run sound: architecture/rules.md
      - Interfaces: architecture/interfaces.md
  - Reference:
      - CLI: cli.md
      - Python API: api.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
