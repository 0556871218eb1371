"""The package's version, for the records that must say which version wrote them."""

__version__ = "0.1.0"
