# Contributors: `pip install pre-commit && pre-commit install` runs these on every commit,
# the same checks as `make lint` (ruff's settings are in pyproject.toml).
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v5.0.0
    hooks:
      - id: check-added-large-files
        args: [--maxkb=1024]      # no file over 1 MB in git; the shipped models in checkpoints/ are the exception
        exclude: ^checkpoints/
