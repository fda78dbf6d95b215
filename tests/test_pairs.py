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
