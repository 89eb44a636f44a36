site_name: toa5g
site_description: 5G Time-of-Arrival and IMU localization of MAVs indoors, simulated in the loop
docs_dir: docs
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [build/docs-src]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            show_attribute_values: false
            heading_level: 3
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - Design: concepts/design.md
      - The radio chain: concepts/radio.md
      - Metrics and bounds: concepts/metrics.md
  - How-to guides:
      - Bring your own estimator: guides/estimators.md
      - Your own deployment and flight: guides/deployments.md
      - Real-network timing: guides/timing.md
      - A closed-loop controller experiment: guides/closed-loop.md
      - Sweeps, locally and on a Ray cluster: guides/sweeps.md
      - Read a Rerun recording: guides/recordings.md
      - Feed other tools: guides/export.md
  - Results against the paper: results.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api.md
