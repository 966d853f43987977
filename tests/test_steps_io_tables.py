"""The named steps of the table and workbook importers (issue 25): each step alone, on small inputs."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from triaxds.exceptions import ReadError
from triaxds.io import columns, records, tables, workbooks


# --------------------------------------------------------------------------------------------
# columns
# --------------------------------------------------------------------------------------------
def test_name_stem_drops_the_trailing_unit_only():
    assert columns.name_stem("q (kPa)") == "q"
    assert columns.name_stem("eps_a [%]") == "eps_a"
    assert columns.name_stem("[kPa]") == "[kPa]"  # only a unit: kept whole
    assert columns.name_stem("Void ratio") == "Void ratio"


def test_is_position_a_digit_string_that_names_nothing():
    assert columns.is_position(2)
    assert columns.is_position(np.int64(0))
    assert columns.is_position("3")
    assert not columns.is_position("3", ["1", "3"])  # a column named "3" is selected by its name
    assert not columns.is_position("q")
    assert not columns.is_position(2.0)


def test_match_name_tries_the_spellings_in_turn():
    names = ["Time", "** eps1", "q (kPa)", "Q", "p'"]
    assert columns.match_name(names, "Time") == 0  # exact
    assert columns.match_name(names, "q") == 2  # without its unit, before any case folding
    assert columns.match_name(names, "time") == 0  # any case
    assert columns.match_name(names, "eps1") == 1  # without the decoration
    assert columns.match_name(names, "P'") == 4
    assert columns.match_name(names, "e") is None


def test_match_name_skips_a_spelling_that_matches_two_columns():
    # without the decoration "*a*" is "a", which both columns spell in lower case: neither is chosen
    assert columns.match_name(["A", "a"], "*a*") is None
    assert columns.match_name(["q [kPa]", "Q [MPa]"], "Q") == 1  # the stem, case kept, is one column
    assert columns.match_name(["a [kPa]", "A [MPa]"], "a [mpa]") == 1  # lower case: one match


def test_find_column_messages_name_the_field():
    with pytest.raises(ReadError, match=r"column position 5 out of range") as err:
        columns.find_column("f.csv", ["a", "b"], 5, 2, "q")
    assert err.value.field == "q"
    with pytest.raises(ReadError, match=r"no names row \(why\); use positions 0..1"):
        columns.find_column("f.csv", None, "a", 2, "q", "why")
    with pytest.raises(ReadError, match=r"column 'c' not found; available columns: \['a', 'b'\]"):
        columns.find_column("f.csv", ["a", "b"], "c", 2, "q")


# --------------------------------------------------------------------------------------------
# workbooks: header pairs, stage table, sheet choice, columns of a sheet
# --------------------------------------------------------------------------------------------
def test_header_pair_in_one_cell_and_over_two():
    pair, nxt = workbooks._header_pair(["Ho [mm]: 76.2", None], 0, 0)
    assert pair == workbooks.HeaderValue("Ho", "mm", 76.2, "A1") and nxt == 1
    pair, nxt = workbooks._header_pair(["Initial  Height (mm)", None, "71.1", "e0:"], 4, 0)
    assert pair == workbooks.HeaderValue("Initial Height", "mm", 71.1, "C5") and nxt == 3


def test_pair_over_two_cells_blank_and_no_key():
    # a key ending with ':' followed by another key is a blank entry; the next key is read after it
    pair, nxt = workbooks._pair_over_two_cells(["e0:", "Gs:", 2.65], 0, 0)
    assert pair == workbooks.HeaderValue("e0", None, None, "A1") and nxt == 1
    # a name without ':' followed by text is a label, no pair
    assert workbooks._pair_over_two_cells(["Project", "Dam"], 0, 0) == (None, 1)
    # a key ending with ':' takes text as its value
    pair, _ = workbooks._pair_over_two_cells(["Sample:", "S-12"], 2, 0)
    assert pair == workbooks.HeaderValue("Sample", None, "S-12", "B3")


def test_spanned_names_fill_merged_cells():
    assert workbooks._spanned_names([None, "V", None, None, "evol."], 6) == [None, "V", "V", "V", "evol.", "evol."]


def test_stage_label_columns():
    assert workbooks._stage_label_columns(["", "Initial", "end sat.", 3.0, "END cons.", "ending"]) == [1, 2, 4]


def test_units_and_values_below_skip_blank_rows():
    rows = [["Initial", "end cons."], [None, None], ["[mm3]", "[mm3]"], [100.0, 90.0], ["x", "y"]]
    units, values = workbooks._units_and_values_below(rows, 0)
    assert units == ["[mm3]", "[mm3]"] and values == [100.0, 90.0]
    assert workbooks._units_and_values_below([["Initial", "end"]], 0) == (None, None)


def test_stage_table_reads_groups_over_labels():
    rows = [
        ["V", None, "evol."],
        ["Initial", "end cons.", "end cons."],
        ["[cm3]", "[cm3]", "[%]"],
        [100.0, 95.0, 5.0],
    ]
    assert workbooks.stage_table(rows, 4) == {
        ("v", "initial"): (100.0, "cm3"),
        ("v", "endcons."): (95.0, "cm3"),
        ("evol.", "endcons."): (5.0, "%"),
    }


def test_sheet_asked_by_name_index_and_digit_name():
    sheets = {"Data": [], "2": [], "Other": []}
    assert workbooks._sheet_asked("f.xlsx", sheets, 0) == ("Data", "sheet 'Data' (index 0, as asked)")
    assert workbooks._sheet_asked("f.xlsx", sheets, "2")[0] == "2"  # a sheet named "2" is its name
    assert workbooks._sheet_asked("f.xlsx", sheets, "1")[0] == "2"  # "1" names no sheet: the index
    with pytest.raises(ReadError, match=r"sheet index 3 out of range"):
        workbooks._sheet_asked("f.xlsx", sheets, 3)
    with pytest.raises(ReadError, match=r"no sheet 'Nope'"):
        workbooks._sheet_asked("f.xlsx", sheets, "Nope")


def test_one_sheet_of_gives_way_to_the_later_stage():
    assert workbooks._one_sheet_of("f.xlsx", ["Data"])[0] == "Data"
    name, why = workbooks._one_sheet_of("f.xlsx", ["Consolidation", "Shear"])
    assert name == "Shear" and "named after an earlier stage" in why
    with pytest.raises(ReadError, match=r"several sheets hold the mapped names"):
        workbooks._one_sheet_of("f.xlsx", ["A", "B"])


def test_choose_sheet_without_names_takes_the_sheet_with_records():
    records = [["a", "b"], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    no_names = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    sheets = {"Notes": [["text"]], "Data": no_names}
    assert workbooks.choose_sheet("f.xlsx", sheets)[0] == "Data"  # no names row needed without names asked
    assert workbooks.choose_sheet("f.xlsx", {"Notes": [["text"]], "Data": records}, wanted=["b"])[0] == "Data"


def test_used_columns_span_records_and_names():
    rows = [[None, None, "q", None], [None, 1.0, 2.0], [None, 3.0, 4.0]]
    assert workbooks._used_columns(rows, (1, 3), 0) == range(1, 3)
    assert workbooks._used_columns(rows, (1, 3), None) == range(1, 3)
    rows[0] = [None, None, None, "note"]
    assert workbooks._used_columns(rows, (1, 3), 0) == range(1, 4)


def test_column_names_and_units():
    rows = [["eps_a [%]", None, "q"], ["[%]", "", "[kPa]"]]
    assert workbooks._column_names(rows, 0, range(3)) == ["eps_a [%]", "column B", "q"]
    assert workbooks._column_names(rows, None, range(3)) is None
    assert workbooks._column_units(rows, 1, range(3), None) == ["%", None, "kPa"]
    assert workbooks._column_units(rows, None, range(3), ["eps_a [%]", "column B", "q"]) == ["%", None, None]


def test_column_values_numbers_times_and_text():
    rows = [[1.0, dt.datetime(2020, 1, 1, 0, 0, 0)], [None, dt.datetime(2020, 1, 1, 0, 1, 0)], ["x", None]]
    values, unit = workbooks._column_values("f.xlsx[D]", rows, [0, 1], 0, "a", "kPa")
    np.testing.assert_array_equal(values, [1.0, np.nan])
    assert unit == "kPa"
    values, unit = workbooks._column_values("f.xlsx[D]", rows, [0, 1, 2], 1, "t", None)
    np.testing.assert_array_equal(values, [0.0, 60.0, np.nan])
    assert unit == "s"
    with pytest.raises(ReadError, match=r"cell A3: text 'x' in numeric column 'a'") as err:
        workbooks._column_values("f.xlsx[D]", rows, [0, 1, 2], 0, "a", None)
    assert err.value.field == "a"


# --------------------------------------------------------------------------------------------
# tables: the names row
# --------------------------------------------------------------------------------------------
def test_names_row_names_numbers_and_mixed():
    assert tables._names_row("f.txt", 3, ["a", "b"], 2) == ["a", "b"]
    assert tables._names_row("f.txt", 3, ["1", "2"], 2) is None
    with pytest.raises(ReadError, match=r"line 3: text 'b' in numeric column 1"):
        tables._names_row("f.txt", 3, ["1", "b"], 2)


def test_header_rows_units_then_names():
    header = [(1, "a  b"), (2, "[%]  [kPa]")]
    assert tables._header_rows("f.txt", header, None, 2, "#") == (["a", "b"], ["%", "kPa"], "")
    assert tables._header_rows("f.txt", [(2, "[%]  [kPa]")], None, 2, "#") == (
        None,
        ["%", "kPa"],
        "a units row but no names row above it",
    )
    names, units, problem = tables._header_rows("f.txt", [(1, "a b c"), (2, "x (kPa)  y")], None, 2, "#")
    assert (names, units, problem) == (["x (kPa)", "y"], ["kPa", None], "")


# --------------------------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------------------------
def test_cleaning_options_are_checked_by_name():
    with pytest.raises(ReadError, match=r"strain_noise must be one of \['drop', 'keep'\], got 'x'"):
        records.monotonic_strain([0.0, 0.1], noise="x", path="f.csv")
    with pytest.raises(ReadError, match=r"on_reversal must be one of \['error', 'truncate', 'envelope'\]") as err:
        records.first_loading([10.0, 20.0], on_reversal="x", path="f.csv", field="p")
    assert err.value.field == "p"
    np.testing.assert_array_equal(records._line_numbers(None, 3), [1, 2, 3])
    np.testing.assert_array_equal(records._line_numbers([5, 9], 2), [5, 9])
