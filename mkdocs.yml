site_name: adaptive-ies
site_description: Adaptive control (LQR + MRAC, L1, concurrent learning, MPC) of the TEDS glycol heat exchanger and any linear plant with matched uncertainty.
repo_name: adaptive-ies
docs_dir: docs
strict: true
# the Griffe extension below is build code, not a page
exclude_docs: |
  _ext/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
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
            docstring_style: numpy
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            show_source: false
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - The closed loop: concepts/loop.md
      - The laws: concepts/laws.md
      - Feasibility: concepts/feasibility.md
      - The supervisor: concepts/supervisor.md
  - How-to guides:
      - Your own plant in TOML: howto/own-plant.md
      - Identification from data: howto/identification.md
      - The deploy study: howto/deploy-study.md
      - Add an adaptive law: howto/add-a-law.md
  - Reference:
      - Architecture: architecture.md
      - Scenario files: scenarios.md
      - L1 and concurrent learning: laws.md
      - Online controller: online.md
      - Deploying on TEDS: deploy.md
      - "The deploy study: what was measured": deploy-results.md
      - MPC and PID baselines: mpc.md
      - Identification: identification.md
      - Reproducing the paper: reproduce.md
      - Monte Carlo: montecarlo.md
      - The controller as an FMU: fmu.md
      - Gymnasium environments: gym.md
      - Running on a plant: runtime.md
      - Performance: performance.md
  - API:
      - api/base.md
      - api/models.md
      - api/control.md
      - api/simulation.md
      - api/online.md
      - api/studies.md
      - api/runtime.md
      - api/envs.md
      - api/fmu.md
      - api/cli.md
      - api/internals.md
  - Changelog: changelog.md
