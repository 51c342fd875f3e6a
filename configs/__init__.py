"""The default hyper-parameter files of ``tpsm-train`` (``ALGO.yaml``).

This folder is installed as the package ``baselines.configs`` (see ``pyproject.toml``),
so an installed wheel finds the same files as a clone of the repository.
"""
