# The documentation site: `mkdocs serve` (live), `mkdocs build --strict` (into site/).
# Tutorials, benchmarks, studies and the API reference pages are added by docs/hooks/pgm_site.py;
# a navigation entry with a `*` lists whatever files exist. The tutorials are shown from their
# executed copies (build/tutorials/, written by `pytest tests/docs/test_tutorials.py`).
site_name: policy-recognition
site_description: >-
  Probabilistic programming for policy recognition: exact inference, EM and priors over what
  an agent does in each state.
docs_dir: docs
site_dir: site
use_directory_urls: false  # the built site works from file:// as well as from a server
exclude_docs: |
  hooks/
  __pycache__/

hooks:
  - docs/hooks/pgm_site.py
watch:  # `mkdocs serve` rebuilds when the added pages or the documented code change
  - tutorials
  - experiments
  - BENCHMARKS.md
  - TESTING.md
  - pgm
  - models
  - inference

theme:
  name: material
  font: false  # no web fonts: the site renders offline
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      accent: indigo

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false  # never: the test run executed them once
      include_source: true
      ignore_h1_titles: true  # the navigation's titles (number and heading) stay
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              warn_missing_types: false
              warn_unknown_params: false  # "train, test: ..." documents two parameters
              returns_multiple_items: false  # a Returns section is one description
            extensions:
              - docs/hooks/griffe_roles.py
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            heading_level: 2
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true  # MathJax (served from the site, see docs/hooks/pgm_site.py) renders it
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Tutorials:
      - tutorials/index.md
      - tutorials/*.ipynb
  - How-to guides:
      - how-to/index.md
      - Fit your own data file: how-to/fit-your-data.md
      - Add an observation model: how-to/observation-model.md
      - Add a prior: how-to/prior.md
      - Add a variant: how-to/variant.md
      - Save and load results: how-to/save-and-load.md
      - Register a class: how-to/registry.md
      - Run a comparison on a cluster: how-to/cluster.md
  - API reference:
      - reference/index.md
      - pgm: reference/pgm.md
      - models: reference/models.md
      - inference: reference/inference.md
  - Benchmarks: benchmarks.md
  - Studies:
      - studies/index.md
      - studies/*.md
  - Testing: testing.md
