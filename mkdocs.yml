# The user documentation: `mkdocs serve` to read it locally, `mkdocs build --strict` to check it
# (tests/test_docs_build.py runs that in CI). Needs the `docs` (or `dev`) extra.
site_name: iclpipe
site_description: Trajectory stores, feature selection and constraint learning from demonstrations
docs_dir: docs
site_dir: site
strict: true
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py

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
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # The source folder of `iclpipe` is pipeline/: docs/hooks.py lays it out as
          # build/docs-src/iclpipe before the build, and the API pages are read from there
          # statically (no import of the package).
          paths: [build/docs-src]
          options:
            allow_inspection: false
            docstring_style: google
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_bases: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            heading_level: 3
            filters: ["!^_"]

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Guides:
      - Ingest data: guide/ingest.md
      - Inspect stores: guide/stores.md
      - Rank features: guide/features.md
      - Learn and evaluate constraints: guide/learn.md
      - Use a learned constraint: guide/use-constraint.md
      - Pipelines: guide/pipelines.md
      - Your own data and environment: guide/own-environment.md
  - Specifications:
      - Trajectory store format v1: spec/trajectory-store.md
  - Reference:
      - Python API: reference/api.md
      - Command line: reference/cli.md
  - Results:
      - Thesis reproduction: reproduction.md
      - Gridworld tuning seeds: tuning-gridworld.md
      - Feature selection: feature-selection.md
      - Driving data: driving.md
      - Speed: speed.md
