"""A campaign's or a suite's ``report.html``: one self-contained page, the kind a CI server keeps as an artifact.

The tests and their verdicts in a table (a campaign is one test), then per test its picture
(:mod:`cosim.campaigns.figures`, embedded as a data: URI), and per flight its status, each measured
value beside its bound and unit, and for each failure the command that re-flies it. The page loads
nothing: its style is inline, its pictures are in it, and its links are anchors within it or relative
paths to the flights' own files in the report's folder (summary.json, results.csv).
"""

from __future__ import annotations

import base64
import html
import os
from pathlib import Path
from typing import Mapping, Sequence

from base.errors import RecordingError

STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
.passed { color: #176917; } .failed { color: #b00020; font-weight: bold; } .error { color: #8a4b00; font-weight: bold; }
.skipped { color: #666; } code { background: #f6f6f6; padding: 1px 4px; }
img { max-width: 100%; border: 1px solid #ddd; }
"""


def _status(row: Mapping) -> str:
    return row["status"]


def _measured(e: Mapping) -> str:
    m, unit = e.get("measured"), e.get("unit")
    text = f"{m:.4g}" if isinstance(m, float) else ("" if m is None else str(m))
    return text + (f" {unit}" if unit and isinstance(m, (int, float)) else "")


def _link(folder: Path, target: str | None, name: str) -> str:
    if not target or not Path(target).exists():
        return ""
    rel = os.path.relpath(target, folder)
    return f'<a href="{html.escape(Path(rel).as_posix())}">{html.escape(name)}</a>'


def _image(png: str | Path | None) -> str:
    if png is None or not Path(png).is_file():
        return "<p>(no picture: nothing recorded to draw)</p>"
    data = base64.b64encode(Path(png).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(Path(png).name)}" src="data:image/png;base64,{data}">'


def anchor(name: str) -> str:
    return "test-" + "".join(c if c.isalnum() else "-" for c in name)


def render(title: str, folder: Path, tests: Sequence[Mapping]) -> str:
    """The page for ``tests`` (each: ``name``, ``skipped``, ``passed``, ``failed``, ``error``, ``wall_s``,
    ``picture`` (a png path), ``flights`` (``seed``, ``repeat``, ``status``, ``error``, ``expectations``,
    ``folder``, ``command``)); links relative to ``folder``, where the page goes."""
    folder = Path(folder)
    out = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>",
           f"<style>{STYLE}</style></head><body><h1>{html.escape(title)}</h1>",
           "<table><tr><th>test</th><th>passed</th><th>failed</th><th>errors</th><th>wall s</th><th>note</th></tr>"]
    for t in tests:
        note = f"skipped: {html.escape(t['skipped'])}" if t.get("skipped") else ""
        out.append(f"<tr><td><a href=\"#{anchor(t['name'])}\">{html.escape(t['name'])}</a></td>"
                   f"<td class=\"passed\">{t.get('passed', 0)}</td><td class=\"failed\">{t.get('failed', 0) or ''}</td>"
                   f"<td class=\"error\">{t.get('error', 0) or ''}</td><td>{t.get('wall_s') or 0:.1f}</td>"
                   f"<td class=\"skipped\">{note}</td></tr>")
    out.append("</table>")
    for t in tests:
        out.append(f"<h2 id=\"{anchor(t['name'])}\">{html.escape(t['name'])}</h2>")
        if t.get("skipped"):
            out.append(f"<p class=\"skipped\">skipped: {html.escape(t['skipped'])}</p>")
            continue
        out.append(_image(t.get("picture")))
        out.append("<table><tr><th>seed</th><th>status</th><th>expectation</th><th>measured</th><th>bound</th>"
                   "<th>files</th></tr>")
        for f in t.get("flights") or ():
            exps = f.get("expectations") or ()
            label = f"{f['seed']}" + (f" (repeat {f['repeat']})" if f.get("repeat") else "")
            files = " ".join(x for x in (_link(folder, f.get("folder") and str(Path(f["folder"]) / "summary.json"),
                                                     "summary"),
                                           _link(folder, f.get("folder") and str(Path(f["folder"]) / "results.csv"),
                                                 "results")) if x)
            span = max(1, len(exps)) + (1 if f["status"] != "passed" and f.get("command") else 0)
            head = (f"<tr><td rowspan=\"{span}\">{label}</td>"
                    f"<td rowspan=\"{span}\" class=\"{_status(f)}\">{html.escape(_status(f))}</td>")
            if not exps:
                out.append(head + f"<td colspan=\"3\">{html.escape(str(f.get('error') or ''))}</td>"
                           f"<td rowspan=\"{span}\">{files}</td></tr>")
            for i, e in enumerate(exps):
                cls = "passed" if e["passed"] else "failed"
                cells = (f"<td class=\"{cls}\">{html.escape(e['name'])}</td><td>{html.escape(_measured(e))}</td>"
                         f"<td>{html.escape(str(e.get('bound') or ''))}"
                         + (f"<br><small>{html.escape(e['detail'])}</small>" if e.get("detail") else "") + "</td>")
                out.append((head if i == 0 else "<tr>") + cells
                           + (f"<td rowspan=\"{span}\">{files}</td>" if i == 0 else "") + "</tr>")
            if f["status"] != "passed" and f.get("command"):
                out.append(f"<tr><td colspan=\"3\">re-fly: <code>{html.escape(f['command'])}</code></td></tr>")
        out.append("</table>")
    out.append("</body></html>")
    return "\n".join(out)


def write(title: str, folder: Path, tests: Sequence[Mapping]) -> Path:
    path = Path(folder) / "report.html"
    try:
        path.write_text(render(title, folder, tests), encoding="utf-8")
    except OSError as e:
        raise RecordingError(f"{path}: cannot write: {e.strerror}") from None
    return path
