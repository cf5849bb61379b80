"""``fmulink test``: a suite of flight tests in one command (cosim.campaigns.suite): every flight isolated, a
JUnit file with a testsuite per scenario, the table, the exit status, the skips with their reason, and no
flaky verdict over repeats in lockstep."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

from bridge import scenario as sc


def test_a_suite_of_flight_tests_in_one_command(cli, tmp_path):
    failing = tmp_path / "too_low.toml"
    failing.write_text(sc.builtin_path("flight_tests/hover_gusts").read_text()
                       + '\n[[expect]]\nname = "claims too much"\nvalue = "altitude"\nmin = 50.0\n')
    no_firmware = tmp_path / "no_firmware.toml"
    no_firmware.write_text(sc.builtin_path("flights/arducopter_square").read_text().replace(
        'autopilot = "ardupilot"   #', f'path = "{tmp_path / "none"}"\nautopilot = "ardupilot"   #', 1))
    junit = tmp_path / "suite.xml"
    proc = cli("test", "flight_tests/gps_loss", "flight_tests/hover_gusts", str(failing), str(no_firmware),
               "--repeat", "2", "--junit", str(junit), "--out", str(tmp_path / "s"), "--json", cwd=tmp_path, timeout=600)
    assert proc.returncode == 1, proc.stderr  # one test failed, no error
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    rows = {t["name"]: t for t in out["tests"]}
    assert rows["flight_tests/gps_loss"]["passed"] == 2 and rows["flight_tests/hover_gusts"]["passed"] == 2
    assert rows["too_low"]["failed"] == 2 and rows["too_low"]["error"] == 0
    assert "not an ArduCopter SITL binary" in rows["no_firmware"]["skipped"]
    assert out["totals"] == {"passed": 4, "failed": 2, "error": 0, "skipped": 1} and out["flaky"] == []
    assert "FAILED: too_low seed 1 (claims too much): fmulink run too_low --seed 1" in proc.stdout
    table = proc.stdout.split("\nFAILED")[0]
    assert "flight_tests/gps_loss" in table and "skipped: " in table and "0 flaky verdicts" in table
    suites = ET.parse(junit).getroot().findall("testsuite")
    assert [s.get("name") for s in suites] == ["fmulink.flight_tests.gps_loss", "fmulink.flight_tests.hover_gusts",
                                               "fmulink.too_low", "fmulink.no_firmware"]
    low = suites[2]
    assert low.get("failures") == "2" and any("re-fly: fmulink run too_low --seed 1" in (f.text or "")
                                              for f in low.iter("failure"))
    assert suites[3].get("skipped") == "1" and suites[3].find("testcase/skipped") is not None
    assert (tmp_path / "s" / "flight_tests-gps_loss" / "repeat-1" / "seed-1" / "results.csv").is_file()


def test_a_suite_says_what_is_wrong_with_its_paths(cli, tmp_path):
    from tests.conftest import assert_one_line_error

    assert_one_line_error(cli("test", str(tmp_path / "nothing_here")), "nothing_here: no such file or folder")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(cli("test", str(tmp_path / "empty")), "no scenario files (*.toml) in this folder")
    assert_one_line_error(cli("test", "flight_tests", "--repeat", "0"), "--repeat must be at least 1")
