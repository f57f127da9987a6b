site_name: wmrsab
site_description: State augmented adaptive backstepping control of a wheeled mobile robot, derived, verified, compiled.
docs_dir: docs
strict: true
theme:
  name: material
  font: false  # system fonts: the site loads nothing from the network
  features:
    - navigation.sections
nav:
  - Home: index.md
  - README: readme.md
  - Getting started: getting-started.md
  - Guides:
      - Tuning gains: tuning.md
      - Firmware: firmware.md
      - Model work: model-work.md
  - Using it:
      - Commands and exit codes: cli.md
      - Sweeps: sweeps.md
      - Trajectories: trajectories.md
      - Scenario keys: parameters.md
  - Background:
      - Modelling choices: modelling.md
      - Numerics: numerics.md
      - Sampled controller: sampled.md
      - The linearised loop: analysis.md
      - Export: export.md
      - Benchmark: benchmark.md
  - API: api.md
  - Contributing: contributing.md
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 3
markdown_extensions:
  - tables
  - admonition
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
extra_css:
  - assets/katex/katex.min.css
extra_javascript:
  - assets/katex/katex.min.js
  - assets/katex/contrib/auto-render.min.js
  - javascripts/katex-init.js
exclude_docs: |
  hooks.py
