site_name: wmrsab
site_description: State augmented adaptive backstepping control of a wheeled mobile robot, derived, verified, compiled.
docs_dir: docs
strict: true
theme:
  name: material
nav:
  - Home: index.md
  - Model work: model-work.md
  - Modelling choices: modelling.md
  - Numerics: numerics.md
  - Sampled controller: sampled.md
  - Export: export.md
  - Benchmark: benchmark.md
  - API: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            heading_level: 3
markdown_extensions:
  - tables
  - admonition
