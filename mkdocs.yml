site_name: torchplan
site_description: Batched, device-resident motion planning in PyTorch
docs_dir: docs
site_dir: site
strict: true
# the README (install, quick start, results) joins the site as its first page; see docs/_hooks.py
hooks:
  - docs/_hooks.py
exclude_docs: |
  _hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - README: readme.md
  - Design: design.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Overview: api/index.md
      - torchplan.knn: api/knn.md
      - torchplan.robot: api/robot.md
      - torchplan.world: api/world.md
      - torchplan.collision: api/collision.md
      - torchplan.planners: api/planners.md
      - torchplan.scenes: api/scenes.md
      - torchplan.envs: api/envs.md
      - torchplan.data: api/data.md
      - torchplan.errors: api/errors.md

theme:
  name: mkdocs

markdown_extensions:
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # some Args entries document two parameters at once ("lower, upper: ..."),
              # which Google style reads as one unknown, untyped parameter
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            heading_level: 2
