"""Matchers of two feature sets (per pair), one module each, registered in the ``vpr_mcap.matchers`` entry points."""
