"""pdjax's version, in a module of its own so that the output writers can stamp it without importing
the package's top (which imports them)."""

__version__ = "0.1.0"  # keep equal to pyproject.toml's
