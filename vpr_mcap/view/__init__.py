"""Viewers for annotated drives: ``vpr-mcap view`` writes a Rerun recording (``rrd.py``)."""
