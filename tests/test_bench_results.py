"""Benchmark results kept as data (bench/results.py): a saved record holds the machine, the date, the commit
and the figures; the report judges each figure against its target."""

from __future__ import annotations

import json

from bench import results


def test_a_saved_result_is_a_record_with_its_machine_date_and_commit(tmp_path, monkeypatch):
    monkeypatch.setattr(results, "RESULTS", tmp_path)
    first = {"bench": "x", "ratios": {"a_vs_b": 0.4, "c_vs_d": 3.0}, "targets": {"a_vs_b": "<= 0.5", "c_vs_d": ">= 4"}}
    path = results.save("x", first, {"rounds": 3})
    results.save("x", dict(first, ratios={"a_vs_b": 0.6, "c_vs_d": 5.0}))
    records = json.loads(path.read_text())
    assert len(records) == 2 and records[0]["options"] == {"rounds": 3}
    r = records[-1]
    assert r["machine"]["cores"] >= 1 and r["machine"]["cpu"] and r["date"][:4].isdigit() and r["commit"]
    rows = results.report().splitlines()
    assert rows[0].startswith("| benchmark | figure | measured | target | met |") and len(rows) == 4  # the latest only
    assert "| x | `a_vs_b` | 0.6 | <= 0.5 | no |" in rows[2] and "| x | `c_vs_d` | 5 | >= 4 | yes |" in rows[3]


def test_targets_are_read_as_the_benches_write_them():
    assert results.met(0.3, "<= 0.5") and not results.met(0.6, "<= 0.5") and results.met(8.1, ">= 8")
    assert results.met(0.9, 1.1) and not results.met(1.2, "1.1")  # a bare number: an upper bound
    assert results.met(True, True) and not results.met(False, True) and results.met(0, "0")
    assert results.met("n/a", "<= 1") is None and results.met(1.0, "report (goal >= 1.0)") is None


def test_a_figure_the_latest_run_lacks_comes_from_the_latest_that_has_it(tmp_path, monkeypatch):
    """A benchmark whose parts run only where their firmware is (autotune's ArduCopter and PX4 rows): each
    figure's row is its latest measurement."""
    monkeypatch.setattr(results, "RESULTS", tmp_path)
    results.save("y", {"ratios": {"a": 0.5, "px4_a": 0.7}, "targets": {"a": "<= 0.8", "px4_a": "<= 0.8"}})
    results.save("y", {"ratios": {"px4_a": 0.6}, "targets": {"px4_a": "<= 0.8"}})
    rows = results.report().splitlines()[2:]
    assert len(rows) == 2 and rows[0].startswith("| y | `a` | 0.5 |") and rows[1].startswith("| y | `px4_a` | 0.6 |")
