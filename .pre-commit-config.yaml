# pre-commit hooks: `pre-commit install` once (pre-commit is in the dev extras), then every
# commit runs them on the staged files. The hooks call the tools of the project's own venv
# (`language: system`), so their versions are the ones pyproject.toml installs and no hook
# repository is fetched.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (strict, whole project as configured in pyproject.toml)
        entry: mypy
        language: system
        pass_filenames: false
        types_or: [python, pyi]
