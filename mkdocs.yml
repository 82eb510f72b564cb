site_name: safin
site_description: Safety-driven interactive lane changing with neural-network planners
docs_dir: docs
strict: true
theme:
  name: mkdocs
  navigation_depth: 3
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
hooks:
  - docs/hooks/cli_reference.py
exclude_docs: |
  hooks/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - The method: method.md
  - Formats: formats.md
  - Command line: cli.md
  - Tutorials:
      - Shield your own planner: tutorials/shield-your-planner.md
      - Train with the shield: tutorials/train-with-the-shield.md
      - Replay real-world data: tutorials/replay-real-world-data.md
  - API reference:
      - Overview: api/index.md
      - safin.sim: api/sim.md
      - safin.safety: api/safety.md
      - safin.planners: api/planners.md
      - safin.learning: api/learning.md
      - safin.experiments: api/experiments.md
      - safin.envs: api/envs.md
      - safin.integrations: api/integrations.md
      - safin.viz: api/viz.md
      - safin (top level): api/core.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            members_order: source
            show_submodules: false
            heading_level: 2
            show_root_heading: true
            show_root_full_path: true
            filters: ["!^_"]
