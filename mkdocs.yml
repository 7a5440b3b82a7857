# The docs site: `mkdocs build --strict` (tests/test_docs.py runs it, so a broken link fails the tests).
# Everything is local: no web fonts, no external scripts or stylesheets; the site works offline.
site_name: dgbench
site_description: A benchmark for dynamic grasping meta-controllers
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 3

nav:
  - Home: index.md
  - Installing: install.md
  - Commands: commands.md
  - The benchmark:
      - The episode and its clock: episode.md
      - Setups: setups.md
      - The pose predictor: predictor.md
      - Baselines and tuning: baselines.md
      - Learning a meta-controller: learning.md
  - Agents:
      - Writing an agent: agents.md
      - Agents in their own process: sandbox.md
      - API reference: api.md
  - Inside dgbench:
      - Layout: layout.md
      - Design: design.md
  - Reports:
      - reports/index.md
      - Baselines and tuning at 0.3.0: reports/0.3.0-baselines.md
      - Meta-controllers at 0.3.0: reports/0.3.0-meta-controllers.md
      - Benchmark 0.3.0, measured: reports/0.3.0-measured.md
      - Throughput: reports/throughput.md

extra:
  generator: false
