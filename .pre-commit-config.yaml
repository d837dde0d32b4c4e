# pre-commit install: ruff's lint (with its fixes) and format on each commit, as `make lint` checks in CI
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
