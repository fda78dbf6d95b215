# pre-commit install: the checks .ci/run makes, before each commit. Local hooks run the tools of the active
# environment (pip install -e ".[all,dev]" pins them), so nothing is downloaded and the versions are CI's.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: pyright
        name: pyright
        entry: pyright
        language: system
        types: [python]
        pass_filenames: false  # the whole configured tree: a change can break a file it does not touch
