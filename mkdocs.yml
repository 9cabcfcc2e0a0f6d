site_name: mbpg
site_description: Model-based and model-free policy gradients, planners (LQR, MPC, MCTS) and imitation on one set of interfaces.
docs_dir: docs
site_dir: site
# `mkdocs build --strict` (make docs) turns every warning into an error: a broken link, a page
# missing from nav, a docstring whose Args name a parameter the signature does not have.
strict: true
# docs/griffe_rst.py is the docstring extension below, not a page.
exclude_docs: |
  *.py

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Getting started: index.md
  - Architecture: architecture.md
  - Pipelines and the mbpg command: pipelines.md
  - API reference:
      - mbpg: api/mbpg.md
      - Comparisons, runs, checkpoints, logs: api/experiment.md
      - mbpg.zoo: api/zoo.md
      - mbpg.learners: api/learners.md
      - mbpg.policies: api/policies.md
      - mbpg.models: api/models.md
      - mbpg.envs: api/envs.md
      - planners: api/planners.md
      - imitation: api/imitation.md
      - pipelines: api/pipelines.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings' reStructuredText roles, literal blocks and tables, shown as Markdown.
            extensions:
              - docs/griffe_rst.py:RstMarkup
            # The library's docstrings are Google style (Args:, Raises:, Attributes:).
            docstring_style: google
            docstring_section_style: list
            merge_init_into_class: true
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            # Public API only: names with a leading underscore are plumbing.
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2
