"""Dataset converters (plugins registered under the `vpr_mcap.converters` entry-point group)."""
