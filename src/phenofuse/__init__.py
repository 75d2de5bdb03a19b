"""phenofuse: close-range multi-sensor wheat phenotyping."""

__version__ = "0.1.0"
