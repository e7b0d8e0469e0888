site_name: qgreedyucb
site_description: Exact and learned delay-optimal, power-constrained transmission schedulers
repo_url: https://github.com/qgreedyucb/qgreedyucb
edit_uri: ""
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial: tutorial.ipynb
  - Concepts: concepts.md
  - Guides:
      - Solving and the trade-off curve: guides/solving.md
      - Learners: guides/learning.md
      - Speed and benchmarks: guides/speed.md
      - The command line: guides/command-line.md
      - The Python API: guides/python.md
      - Experiment files and the results store: guides/experiments.md
      - Ray: guides/ray.md
      - Gymnasium and Stable-Baselines3: guides/gymnasium.md
      - General systems: guides/general-systems.md
      - Many users: guides/users.md
      - Reproducing the paper: guides/reproduce.md
      - The frontier study: guides/frontier.md
      - Learning under a power budget: guides/power-budget.md
      - Changing traffic: guides/changing-traffic.md
      - Step sizes: guides/step-sizes.md
      - Tuning a learner: guides/tuning.md
      - The loop cache: guides/loop-cache.md
      - Writing a new learner: guides/new-learner.md
      - Writing a new study: guides/new-study.md
  - Results:
      - The reproduction report: reproduction/report.md
      - The frontier: frontier/frontier.md
      - Learning under a power budget: budget/budget.md
      - Changing traffic: traffic/traffic.md
      - Step sizes: stepsize/stepsize.md
      - Many users, learned: manyusers/manyusers.md
      - Tuning:
          - Overview: tuning/index.md
          - Q-greedyUCB, B=12: tuning/qgreedyucb-B12/tune.md
          - Q-learning, B=12: tuning/qlearning-B12/tune.md
          - Q-greedyUCB, B=50: tuning/qgreedyucb-B50/tune.md
  - Guarantees: guarantees.md
  - Modelling choices: modelling-choices.md
  - API reference:
      - Overview: reference/index.md
      - The system: reference/system.md
      - Solvers: reference/solve.md
      - Learners: reference/learn.md
      - Experiments: reference/experiments.md
      - Studies: reference/studies.md
      - Tuning: reference/tune.md
      - Gymnasium environments: reference/env.md
      - Utilities: reference/utilities.md
      - Command line: reference/cli.md
  - Architecture: architecture.md
  - Development: development.md
  - Changelog: changelog.md

not_in_nav: |
  reproduction/budget.md
  reproduction/frontier.md
  reproduction/traffic.md
  reproduction/stepsize.md
  reproduction/manyusers/manyusers.md

exclude_docs: |
  reproduction/results/
  stepsize/results/
  manyusers/results/
  reproduction/manyusers/results/
  tuning/*/results/
  tuning/*/study.db
  */manifest.json
  */*/manifest.json
  reproduction/report.html
  hooks.py

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocs-jupyter:
      execute: true
      allow_errors: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - mkdocs_click
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
