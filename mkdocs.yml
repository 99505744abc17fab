site_name: rlfj
site_description: Simulate and regression-test controllers of rigid-link, flexible-joint robot arms in DART
repo_url: https://github.com/rlfj/rlfj
edit_uri: ""
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

hooks:
  - docs/hooks/scenario_reference.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            docstring_style: google
            members_order: source
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true

exclude_docs: |
  hooks/

nav:
  - Home: index.md
  - User guide:
      - Your own robot: guide/own-robot.md
      - Scenarios: guide/scenarios.md
      - Controllers and the model: guide/controllers.md
      - Stability analysis: guide/stability.md
      - Faults: guide/faults.md
      - Suites and CI: guide/suites.md
      - Tune: guide/tune.md
      - Identify from logs: guide/identify.md
      - Outputs and viewers: guide/outputs.md
      - Output configuration: guide/outputs-config.md
      - The command line: guide/cli.md
  - Reference:
      - Scenario file: reference/scenario.md
      - Python API: reference/api.md
  - Performance: performance.md
  - Architecture: architecture.md
  - Changelog: changelog.md
  - Contributing: contributing.md
