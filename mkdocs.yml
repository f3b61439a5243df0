site_name: uvsopt
site_description: Uncalibrated visual servoing and planning for robot arms
docs_dir: docs
site_dir: site
strict: true
# models/README.md and CHANGELOG.md live outside docs/; docs/site_hooks.py adds them as pages.
hooks:
  - docs/site_hooks.py
exclude_docs: |
  site_hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Running on your own arm: own_arm.md
  - Examples: examples.md
  - Scenarios: scenarios.md
  - API by example: api.md
  - API reference: reference.md
  - The method: method.md
  - Through pixels: pixels.md
  - Architecture: architecture.md
  - Estimation choices: estimation_choices.md
  - Results: results.md
  - Fault campaign: fault_campaign.md
  - Robot models: models.md
  - Changelog: changelog.md
theme:
  name: mkdocs
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - fenced_code
plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
