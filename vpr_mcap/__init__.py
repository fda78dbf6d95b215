"""vpr-mcap: visual place recognition verification on robot drive logs stored as MCAP."""

__version__ = "0.1.0"
