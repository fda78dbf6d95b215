"""The tool's version, in a module of its own: what provenance records and ``vpr-mcap --version`` says, importable
from every layer without the package's public API above it (pyproject.toml's ``version`` is the same string)."""

__version__ = "0.1.0"
