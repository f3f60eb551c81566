# The documentation site: `python -m mkdocs build --strict` (the `docs` extra; CI builds it).
site_name: tvflow
site_description: Model predictive control of laser-induced thermoviscous flows
docs_dir: docs
strict: true
# The hook lays out the sources as the installed package for the API reference.
hooks:
  - docs/hooks/api_sources.py
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  # Includes files verbatim (the plug-in example of controllers.md is the tested file).
  - pymdownx.snippets:
      base_path: [docs/examples]
      check_paths: true

# Every broken page link or anchor fails the strict build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # The sources laid out as the installed package (docs/hooks/api_sources.py).
          paths: [build/api-src]
          options:
            docstring_style: google
            # Docstrings give units and shapes in words, not types: do not ask for types.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

nav:
  - Home: index.md
  - Using tvflow:
      - Demos and the viewer: demos.md
      - The command line: cli.md
      - Scenario files: scenarios.md
      - Controllers: controllers.md
      - Objectives: objectives.md
      - The loop, record and replay: loop.md
      - The simulated sample: sample.md
      - Real time: realtime.md
  - The rig:
      - Hardware and calibration: hardware.md
      - The LabVIEW TCP bridge: bridge.md
      - In the lab: lab.md
  - Model and studies:
      - The flow model and its kernels: kernels.md
      - Sweeps and tuning: sweeps.md
      - Performance: performance.md
  - Architecture: architecture.md
  - API reference:
      - api/index.md
      - tvflow.core: api/core.md
      - tvflow.kernels: api/kernels.md
      - tvflow.engine: api/engine.md
      - tvflow.engine.calibration: api/calibration.md
      - tvflow.engine.goals: api/goals.md
      - tvflow.studies: api/studies.md
      - tvflow.hardware: api/hardware.md
      - tvflow.viz: api/viz.md
