"""fbpress runtime: the controller service that runs on the press's industrial PC.

Nothing in this package imports ``hil_sim`` or ``tuning``; the service installs
and runs without them (enforced by the import-linter contract in pyproject.toml
and by ``tests/test_architecture.py``).
"""

__version__ = "0.1.0"
