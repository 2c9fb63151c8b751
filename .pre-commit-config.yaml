# `pre-commit install` once; then ruff and mypy run on every commit, with the tools the
# project's venv already has (`make test` or `make lint` makes it). Local hooks: nothing is
# fetched from the network, and the versions are the ones CI runs.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (graphloc/)
        entry: .venv/bin/mypy
        language: system
        types: [python]
        files: ^graphloc/
        pass_filenames: false  # the whole package, as `make lint` checks it
