"""Pair-list parsing: the project's CSV and the EE5346 text format, bad lines named by line."""

import pytest

from vpr_mcap.errors import InputError
from vpr_mcap.pairs import read_pairs


def test_ee5346_format_converts_microseconds_to_nanoseconds(tmp_path):
    f = tmp_path / "list.txt"
    f.write_text("Autumn_mini_query/1418133900097164.jpg, Night_mini_ref/1418756902148236.jpg, 1\n"
                 "Autumn_mini_query/1418133900097165.jpg, Night_mini_ref/1418756902148237.jpg, 0\n\n")
    a, b = read_pairs(f)
    assert a.query_timestamp == 1418133900097164000 and a.reference_timestamp == 1418756902148236000
    assert (a.label, b.label) == (1, 0)
    assert (a.query_folder, a.reference_folder, b.line) == ("Autumn_mini_query", "Night_mini_ref", 2)


def test_ee5346_two_columns_are_unlabelled(tmp_path):
    f = tmp_path / "val.txt"
    f.write_text("Autumn_mini_val_query/1418134692926749.jpg, Night_mini_val_ref/1418755705123185.jpg\n")
    (p,) = read_pairs(f)
    assert p.label is None and p.reference_timestamp == 1418755705123185000


def test_csv_with_columns_in_any_order(tmp_path):
    f = tmp_path / "pairs.csv"
    f.write_text("# my pairs\nreference_timestamp,query_timestamp,label,query_drive\n20,10,1,day\n40,30,,day\n")
    a, b = read_pairs(f)
    assert (a.query_timestamp, a.reference_timestamp, a.label, a.query_drive) == (10, 20, 1, "day")
    assert b.label is None and b.line == 4


@pytest.mark.parametrize("text, line, words", [
    ("Autumn/1.jpg, Night/2.jpg, 1\nAutumn/3.jpg, Night/x.jpg, 1\n", 2, "not '<folder>/<timestamp>.jpg'"),
    ("Autumn/1.jpg, Night/2.jpg, 7\n", 1, "label '7'"),
    ("Autumn/1.jpg\n", 1, "found 1 fields"),
    ("query_timestamp,reference_timestamp\n1,2\n3\n", 3, "expected 2 fields"),
    ("query_timestamp,reference_timestamp\n1.5,2\n", 2, "not an integer"),
    ("query_timestamp,label\n1,1\n", 1, "reference_timestamp"),
])
def test_bad_lines_name_file_and_line(tmp_path, text, line, words):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        read_pairs(f)
    assert err.value.line == line and words in err.value.message and str(f) in str(err.value)


def test_csv_with_a_utf8_byte_order_mark(tmp_path):
    f = tmp_path / "excel.csv"
    f.write_bytes("\ufeffquery_timestamp,reference_timestamp,label\n10,20,1\n".encode("utf-8"))
    (p,) = read_pairs(f)
    assert (p.query_timestamp, p.reference_timestamp, p.label) == (10, 20, 1)


# ---------------------------------------------------------------- issue 18 class 9 and issue 19 item 5: what was
# expected and what was seen


@pytest.mark.parametrize("text, line, words", [
    # str.isdigit() and int() take these; a timestamp is ASCII digits
    ("Autumn/14181339²0097164.jpg, Night/1418756902148236.jpg, 1\n", 1,
     "image name 'Autumn/14181339²0097164.jpg' is not '<folder>/<timestamp>.jpg': its timestamp '14181339²0097164' "
     "holds '²', expected the ASCII digits 0-9 (microseconds)"),
    ("Autumn/1418133900097164.jpg, Night/１４１８７５６９０２１４８２３６.jpg\n", 1,
     "holds '０', '１', '２' and 7 more, expected the ASCII digits"),
    ("query_timestamp,reference_timestamp\n1418133900097164000,1418756902148236⁰⁰⁰\n", 2,
     "reference_timestamp '1418756902148236⁰⁰⁰' is not an integer (nanoseconds): it holds '⁰', not only the ASCII "
     "digits 0-9"),
    ("query_timestamp,reference_timestamp\n1_000,2\n", 2, "query_timestamp '1_000' is not an integer (nanoseconds)"),
    ("query_timestamp,reference_timestamp\n1418133900.097164,2\n", 2,
     "'1418133900.097164' is not an integer (nanoseconds): a decimal number, expected an integer of nanoseconds"),
    ("query_timestamp,reference_timestamp\n-5,2\n", 2, "a signed number"),
    ("query_timestamp,reference_timestamp\n99999999999999999999,2\n", 2, "beyond any time an int64"),
    # a CSV without its header
    ("1418131265676471000,1418756902148236000,1\n", 1,
     "a CSV pair list without its header: expected the first line to name the columns "
     "('query_timestamp,reference_timestamp,label'), found '1418131265676471000,1418756902148236000,1'"),
    # neither format
    ("hello world\n", 1, "not a pair list: expected a CSV header ('query_timestamp,reference_timestamp,label') or an "
                         "EE5346 line ('<folder>/<timestamp>.jpg, <folder>/<timestamp>.jpg[, label]'), "
                         "found 'hello world'"),
    # a missing comma, in either format
    ("Autumn/1418133900097164.jpg Night/1418756902148236.jpg, 1\n", 1,
     "expected '<folder>/<timestamp>.jpg, <folder>/<timestamp>.jpg[, label]' (comma-separated), found 2 fields: "
     "'Autumn/1418133900097164.jpg Night/1418756902148236.jpg, 1' (a missing comma?)"),
    ("query_timestamp,reference_timestamp,label\n1418133900097164000 1418756902148236000,1\n", 2,
     "expected 3 fields (query_timestamp,reference_timestamp,label), found 2: '1418133900097164000 "
     "1418756902148236000,1' (a missing comma?)"),
    # label columns of the wrong type
    ("query_timestamp,reference_timestamp,label\n1,2,true\n", 2,
     "label 'true' is not 0, 1 or empty (1: same place, 0: not, empty: unknown)"),
    ("query_timestamp,reference_timestamp,label\n1,2,0.5\n", 2, "label '0.5' is not 0, 1 or empty"),
    # another separator
    ("query_timestamp;reference_timestamp;label\n1;2;1\n", 1, "the header's columns are separated by ';': expected "
                                                             "commas"),
])
def test_lists_that_are_not_what_they_seem_say_what_was_expected_and_found(tmp_path, text, line, words):
    f = tmp_path / "list.txt"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as err:
        read_pairs(f)
    assert (err.value.line, err.value.path) == (line, f) and words in err.value.message, err.value.message


def test_labels_written_as_floats_by_a_spreadsheet_are_read(tmp_path):
    f = tmp_path / "pandas.csv"
    f.write_text("query_timestamp,reference_timestamp,label\n10,20,1.0\n30,40,0.0\n50,60,\n")
    assert [p.label for p in read_pairs(f)] == [1, 0, None]
