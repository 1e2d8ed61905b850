"""The graphloc version, kept apart so that any layer can read it without the package API."""

__version__ = "0.1.0"
