"""Dynamic-object detectors, registered in the ``vpr_mcap.detectors`` entry points."""
