site_name: torchik
site_description: Learning robot inverse kinematics with local models in PyTorch
repo_name: torchik
docs_dir: docs
strict: true
use_directory_urls: false

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    scheme: default

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              warn_unknown_params: false
              warn_missing_types: false
              warnings: false
            filters: public
            show_source: false
            show_if_no_docstring: true
            show_root_heading: false
            show_root_full_path: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            heading_level: 2

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Installation: install.md
  - Guides:
      - Reproducing the study: guides/study.md
      - The models: guides/models.md
      - Robots and data sets: guides/robots.md
      - Pose IK: guides/pose-ik.md
      - IK in motion: guides/ik-in-motion.md
      - Collision-aware IK: guides/collision.md
      - Calibration: guides/calibration.md
      - Seeing the arm: guides/viewer.md
      - The study on Ray: guides/ray.md
      - Benchmarks: guides/benchmarks.md
      - Troubleshooting: guides/troubleshooting.md
  - API reference:
      - Overview: api/index.md
      - torchik.models: api/models.md
      - torchik.quantizers: api/quantizers.md
      - torchik.robots: api/robots.md
      - torchik.data: api/data.md
      - torchik.metrics: api/metrics.md
      - torchik.ik: api/ik.md
      - torchik.calibration: api/calibration.md
      - torchik.collision: api/collision.md
      - torchik.viz: api/viz.md
      - torchik.study: api/study.md
