# The docs site: mkdocs build --strict (run by .ci/run after the tests); pip install -e ".[docs]".
site_name: deepnoma
site_description: >-
  Reinforcement-learning trajectory planning for multi-UAV uplink NOMA networks, on PyTorch and
  TorchRL.
docs_dir: docs
site_dir: site
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - toc.follow
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

# The configuration and command references are written from the code at build time.
hooks:
  - docs/hooks/reference.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_section_style: list
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

validation:
  anchors: warn

nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Guide:
      - Training, runs and evaluation: training.md
      - Sweeps and stacked seeds: sweeps.md
      - The command line: cli.md
      - The environment and its faces: envs.md
      - Learners: learners.md
      - The paper's algorithm, step for step: sequential.md
      - Physics and modelling choices: physics.md
      - Channel models: channel-models.md
      - Figures and statistics: figures-and-statistics.md
      - Extending deepnoma: extending.md
      - Resuming runs: resume.md
      - Function approximation: approximation.md
  - Results:
      - Reproduction and studies: studies.md
      - Benchmarks: benchmarks.md
      - Benchmark log: benchmark-log.md
  - Reference:
      - Commands: reference/commands.md
      - Configuration: reference/config.md
      - API:
          - Physics and grid: api/physics.md
          - Configs: api/config.md
          - Scenario parts: api/scenario.md
          - Environments: api/envs.md
          - Learners: api/agents.md
          - Approximation and compiled loops: api/approx.md
          - Oracles and baselines: api/oracles.md
          - Training: api/training.md
          - Evaluation: api/evaluation.md
          - Sweeps, plugins and errors: api/misc.md
  - Project:
      - Changelog: changelog.md
      - Contributing: contributing.md
