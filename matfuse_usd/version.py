"""The package version: recorded in every output's provenance and in the batch cache key."""

__version__ = "0.1.0"  # keep equal to setup.cfg's version
