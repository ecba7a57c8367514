# The documentation site: `pip install -e ".[docs]" && mkdocs serve` (CI runs `mkdocs build --strict`).
site_name: formation_env
site_description: >-
  Formation control of omnidirectional robots along one path: a PettingZoo/Gymnasium env, the paper's
  distributed NMPC, and RL baselines
docs_dir: docs
site_dir: site
exclude_docs: |
  _hooks/
theme:
  name: mkdocs
nav:
  - Home: index.md
  - The environment: environment.md
  - Integrations: integrations.md
  - Scenario families: scenarios.md
  - Controllers: controllers.md
  - NMPC design notes: nmpc.md
  - Training and shipped models: training.md
  - Results: results.md
  - Performance: performance.md
  - Reliability: reliability.md
  - Commands: commands.md
  - Versions: versions.md
  - API reference: api.md
strict: true
validation:
  omitted_files: warn
  not_found: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
hooks:
  - docs/_hooks/cli_help.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
