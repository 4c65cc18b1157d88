"""The periodic statuses' dear parts: histogram reports remade once a period, JSON spliced from text."""

from __future__ import annotations

import json

from contract import jsontext
from contract.latency import LatencyHistogram, window


def test_a_histogram_report_is_kept_until_it_is_max_age_old_and_windows_between_reports_stay_exact() -> None:
    h = LatencyHistogram()
    h.add_ns(10_000)
    first = h.report(1.0, now=100.0)
    h.add_ns(20_000)
    assert h.report(1.0, now=100.9) is first and first["n"] == 1  # still the one made at 100.0
    second = h.report(1.0, now=101.0)
    assert second is not first and second["n"] == 2
    assert window(second, first) == {20: 1}
    assert json.loads(h.report_json(1.0, now=101.5)) == second


def test_spliced_json_reads_back_as_the_document_and_only_identical_objects_are_swapped() -> None:
    h = LatencyHistogram()
    for ns in (1_000, 3_000, 3_500, 250_000):
        h.add_ns(ns)
    report = h.report(1.0, now=0.0)
    lookalike = dict(report)  # equal, not the same object: encoded normally
    doc = {"state": "engaged", "commands": {"latency_hist": report, "n": [1, 2.5, None]},
           "copy": lookalike, "text": "a \x00part string\u0000 with NULs"}
    text = jsontext.dumps(doc, {id(report): h.report_json(1.0, now=0.0)})
    assert json.loads(text) == doc


def test_a_part_whose_text_differs_from_its_value_is_what_gets_written() -> None:
    marker = {"n": 0}
    text = jsontext.dumps({"a": marker, "b": {"c": marker}}, {id(marker): '{"n": 7}'})
    assert json.loads(text) == {"a": {"n": 7}, "b": {"c": {"n": 7}}}
