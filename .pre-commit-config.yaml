# Hooks run the tools of the active environment (pip install -e ".[dev]"), so they need no
# downloads and use the versions CI uses. Install once with: pre-commit install
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types_or: [python, pyi, markdown]
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        pass_filenames: false  # the files and per-module settings are in pyproject.toml
        types: [python]
