"""phenofuse: close-range multi-sensor wheat phenotyping."""

__version__ = "0.1.0"

# The configuration composes every stage's parameter model, and stage modules import the
# configuration's base classes: importing it first, here, gives every entry point the same
# (acyclic) import order.
from phenofuse import config as _config  # noqa: E402, F401
