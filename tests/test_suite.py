"""``fmulink test``: a suite of flight tests in one command (cosim.campaigns.suite): every flight isolated, a
JUnit file with a testsuite per scenario, the table, the exit status, the skips with their reason, and no
flaky verdict over repeats in lockstep."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from bridge import scenario as sc


@pytest.mark.slow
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
    page = _page(tmp_path / "s" / "report.html")
    assert len(page.images) == 3 and "test-no-firmware" in page.ids  # a picture per test flown; the skipped one
    assert "re-fly: " in page.text and "fmulink run too_low --seed 1" in page.text and "claims too much" in page.text


class _Page:
    """What a report.html holds: its images (decoded), its ids, its links, its text."""

    def __init__(self, path):
        import base64
        from html.parser import HTMLParser

        page = self
        page.images, page.ids, page.links, page.loads, chunks = [], set(), [], [], []

        class Parser(HTMLParser):
            def handle_starttag(self, tag, attrs):
                a = dict(attrs)
                if "id" in a:
                    page.ids.add(a["id"])
                if tag == "img":
                    head, _, data = a["src"].partition(",")
                    assert head == "data:image/png;base64", a["src"][:60]
                    page.images.append(base64.b64decode(data))
                if tag == "a":
                    page.links.append(a["href"])
                page.loads += [a[k] for k in ("src", "href") if k in a and tag in ("script", "link", "iframe")]

            def handle_data(self, data):
                chunks.append(data)

        Parser().feed(path.read_text(encoding="utf-8"))
        page.text = " ".join(chunks)


def _page(path) -> _Page:
    """report.html read and checked to be whole on its own: every picture in it (a PNG), every link an anchor
    it holds or a file beside it, nothing loaded from elsewhere."""
    page = _Page(path)
    assert page.images and all(img.startswith(b"\x89PNG") for img in page.images)
    assert not page.loads, page.loads
    for href in page.links:
        assert (href[1:] in page.ids) if href.startswith("#") else (path.parent / href).is_file(), href
    return page


@pytest.mark.slow
def test_a_suites_page_loads_in_a_headless_browser_with_no_network(cli, tmp_path):
    """report.html in a real browser (headless Chromium, every host unresolvable): its pictures decode, its
    anchors land. Skipped, saying so, where no Chromium is installed (FMULINK_CHROMIUM names one)."""
    import os
    import shutil
    import subprocess

    import pytest

    browser = os.environ.get("FMULINK_CHROMIUM") or next(
        (b for b in ("chromium", "chromium-browser", "google-chrome", "chrome") if shutil.which(b)), None)
    if browser is None:
        pytest.skip("no Chromium: install one (apt-get install chromium) or set FMULINK_CHROMIUM for the browser test")
    failing = tmp_path / "too_low.toml"
    failing.write_text(sc.builtin_path("flight_tests/hover_gusts").read_text()
                       + '\n[[expect]]\nname = "claims too much"\nvalue = "altitude"\nmin = 50.0\n')
    proc = cli("test", "flight_tests/gps_loss", str(failing), "--out", str(tmp_path / "s"), cwd=tmp_path, timeout=600)
    assert proc.returncode == 1, proc.stderr
    page = tmp_path / "s" / "report.html"
    probe = tmp_path / "s" / "probe.html"  # the page, and a script that says what the browser made of it
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", """<script>
window.addEventListener("load", () => {
  const imgs = [...document.images];
  const anchors = [...document.querySelectorAll('a[href^="#"]')];
  const out = document.createElement("pre"); out.id = "probe";
  out.textContent = JSON.stringify({images: imgs.length, decoded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
    anchors: anchors.length, landed: anchors.filter(a => document.getElementById(a.hash.slice(1))).length,
    tests: document.querySelectorAll("h2").length});
  document.body.appendChild(out);
});
</script></body>"""), encoding="utf-8")
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--host-resolver-rules=MAP * ~NOTFOUND",
                          "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120)
    import json as _json
    import re

    found = re.search(r'<pre id="probe">(.*?)</pre>', dom.stdout, re.S)
    assert found, (dom.returncode, dom.stderr[-2000:])
    seen = _json.loads(found.group(1).replace("&quot;", '"'))
    assert seen["images"] == 2 and seen["decoded"] == 2, seen
    assert seen["anchors"] == seen["landed"] == 2 and seen["tests"] == 2, seen


def test_a_suite_says_what_is_wrong_with_its_paths(cli, tmp_path):
    from tests.conftest import assert_one_line_error

    assert_one_line_error(cli("test", str(tmp_path / "nothing_here")), "nothing_here: no such file or folder")
    (tmp_path / "empty").mkdir()
    assert_one_line_error(cli("test", str(tmp_path / "empty")), "no scenario files (*.toml) in this folder")
    assert_one_line_error(cli("test", "flight_tests", "--repeat", "0"), "--repeat must be at least 1")
