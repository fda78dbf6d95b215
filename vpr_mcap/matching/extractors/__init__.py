"""Feature extractors (per frame), one module each, registered in the ``vpr_mcap.extractors`` entry points."""
