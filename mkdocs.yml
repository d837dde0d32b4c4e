site_name: torchrl-fpo
site_description: Fingerprint Policy Optimisation (Paul, Osborne & Whiteson, ICML 2019) as TorchRL components
docs_dir: docs
exclude_docs: |
  _ext/
site_dir: site
strict: true
nav:
  - Home: index.md
  - Install: install.md
  - Configuration: configuration.md
  - Metrics: metrics.md
  - Algorithm: algorithm.md
  - Architecture: architecture.md
  - Performance: performance.md
  - Running many runs: cluster.md
  - API:
      - Variables and the θ transform: api/variables.md
      - Environments and adapters: api/envs.md
      - Models, TRPO and the loop: api/training.md
      - J estimation and fingerprints: api/evaluation.md
      - Bayesian optimisation: api/bo.md
      - Schedules and baselines: api/methods.md
      - Checkpoints and reports: api/runs.md
  - Changelog: changelog.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles   # the docstrings' :class: / :meth: roles as cross-references
            show_source: false
            docstring_style: google
            members_order: source
            show_root_heading: true
            heading_level: 2
            merge_init_into_class: true
