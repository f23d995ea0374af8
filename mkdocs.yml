# The documentation site: ./run docs builds it into site/ (offline, warnings are errors).
site_name: fabkit
site_description: Design, fabricate and measure deployable strip structures (C-meshes)
docs_dir: docs
site_dir: site
strict: true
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
  - pymdownx.superfences
hooks:
  - tools/mkdocs_hooks.py
plugins:
  - search
  - mkdocs-jupyter:
      # notebooks/*.ipynb: the executed copies of the test run (tools/mkdocs_hooks.py)
      include: ["notebooks/*.py", "notebooks/*.ipynb"]
      execute: true
      execute_ignore: ["*.ipynb"]
      allow_errors: false
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
nav:
  - Guide: index.md
  - Architecture: architecture.md
  - Solver: solver.md
  - Strips: strips.md
  - Panels: panels.md
  - Inverse design: design.md
  - Deployment: deploy.md
  - Batch runs: batch.md
  - Scans: scans.md
  - Photo measurement: photo.md
  - Notebooks:
      - C-mesh basics: notebooks/01_cmesh_basics.py
      - Design to cut files: notebooks/02_design_to_cut_files.py
      - Scan to report: notebooks/03_scan_to_report.py
      - Deployment: notebooks/04_deploy.py
      - Inverse design: notebooks/05_inverse_design.py
      - Photo measurement: notebooks/06_photo_measurement.py
      - Batch runs: notebooks/07_batch.py
  - API reference:
      - solver: api/solver.md
      - fabkit: api/fabkit.md
      - scans: api/scans.md
