site_name: fmcw-calib
site_description: Dispersion-compensation calibration for dual-interferometer FMCW laser ranging
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.follow
    - content.code.copy

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Getting started: index.md
  - Command line: cli.md
  - Lab files: files.md
  - Scenes: scenes.md
  - Many captures: batches.md
  - Service: service.md
  - Uncertainty: uncertainty.md
  - Hard cases: hard-cases.md
  - Benchmarks: benchmarks.md
  - Figures behind the defaults: figures.md
  - Architecture: architecture.md
  - Model: model.md
  - API reference:
      - api/index.md
      - calib: api/calib.md
      - estimators: api/estimators.md
      - calib.core: api/core.md
      - calib.dsp: api/dsp.md
      - calib.io: api/io.md
      - calib.sim: api/sim.md
      - calib.pipeline: api/pipeline.md
      - calib.calibration: api/calibration.md
      - calib.report: api/report.md
      - calib.service: api/service.md
      - calib.cli: api/cli.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_source: false
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
