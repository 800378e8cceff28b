"""The package version, in a module of its own so that the package's parts can read it
without importing the package (which imports them)."""

__version__ = "0.1.0"
