site_name: inerjax
site_description: Differentiable simulation and design of running robots with a spring-inerter leg
docs_dir: docs
site_dir: site
strict: true
# Links and anchors that do not resolve fail the build (with --strict).
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  robust/**/history.csv
  figures.json
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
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
          paths: [src]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: google
            # Types are in the signatures where they help; a parameter whose docstring
            # gives its shape and unit needs no annotation.
            docstring_options:
              warn_missing_types: false
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model: model.md
  - Periodic gaits: gaits.md
  - Sweeps: sweeps.md
  - Design optimisation: optimisation.md
  - Robustness and co-design: robustness.md
  - Command line:
      - cli/index.md
      - cli/translational.md
      - cli/simulate.md
      - cli/gait.md
      - cli/sweep.md
      - cli/optimise.md
      - cli/pareto.md
  - Run folders and long jobs: running-jobs.md
  - API reference: api.md
  - Performance and the engine: performance.md
  - Development: development.md
  - Changelog: changelog.md
