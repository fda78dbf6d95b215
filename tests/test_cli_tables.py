"""Terminal table column names: a matcher's variants are shortened to their suffixes, anything else is kept."""

from vpr_mcap.learn.report import column_names as _column_names


def test_variants_of_one_matcher_are_named_by_suffix():
    methods = ["aliked-lightglue", "aliked-lightglue+icp", "aliked-lightglue+icp+yolo+ransac"]
    assert _column_names(methods) == ("aliked-lightglue", ["count", "+icp", "+icp+yolo+ransac"])


def test_unrelated_methods_keep_their_names():
    methods = ["sift", "orb", "pp", "pp+icp"]
    assert _column_names(methods) == ("", methods)
    # a name that merely starts with the base (no "+") is not a variant of it
    assert _column_names(["pp", "ppx"]) == ("", ["pp", "ppx"])
    assert _column_names(["pp"]) == ("", ["pp"])
