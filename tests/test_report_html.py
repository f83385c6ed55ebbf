"""``index.html``: one self-contained page per run folder (here a ``simulate``
folder; the sweep and tune pages are checked where test_sweep.py and
test_tune.py make their folders), and that page in a real headless browser."""

import base64
import json
import pathlib
import re

import pytest

import _browser  # tests/_browser.py
from mrmjax import _report_html


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/(?:png|gif);base64,([A-Za-z0-9+/=]+)"', page)]


def test_simulation_page_is_self_contained(tiny_run):
    page = (tiny_run / "index.html").read_text()
    m = json.loads((tiny_run / "metrics.json").read_text())["tiny"]
    imgs = _images(page)
    assert imgs == [(tiny_run / f).read_bytes() for f in m["figures"]]  # every figure, embedded whole
    assert "<script" not in page and "http://" not in page and "https://" not in page
    assert "damping active (min |det Ĵ| = " in page and "all values finite" in page  # the health flags
    assert f"{m['accepted_steps']} / {m['rejected_steps']}" in page and "horizon = 0.05" in page
    assert "base = [[0.0, 0.0], [0.3, -0.2], [-0.25, 0.15], [0.1, 0.4]]" in page  # the configuration


def test_flags_name_what_went_wrong():
    m = {"nonfinite": True, "stalled": True, "damping_active": False, "min_det_jhat": 0.4, "controller": "c43",
         "settle_time_1e-2": None}
    got = _report_html.simulation_flags(m)
    assert got == [("non-finite values", "bad"), ("integrator stalled", "bad"), ("damping never active", "ok"),
                   ("not settled below 1e-2 m", "warn")]
    assert _report_html.figures([pathlib.Path("/nonexistent/fig.png")]) == "<p>missing figure: fig.png</p>"


def test_simulation_page_in_a_browser(tiny_run):
    m = json.loads((tiny_run / "metrics.json").read_text())["tiny"]
    _browser.check_page(tiny_run / "index.html", len(m["figures"]))


def test_the_browser_check_sees_errors_requests_and_broken_images(tmp_path):
    """The check itself can fail: a console error, a missing file and a request
    that leaves the page are all reported."""
    if _browser.find() is None:
        pytest.skip(_browser.HOW_TO_ENABLE)
    page = tmp_path / "bad.html"
    page.write_text('<!doctype html><html><body><img src="missing.png"><script>console.error("boom")</script>'
                    "</body></html>")
    r = _browser.load(page)
    assert "boom" in r["errors"] and any("missing.png" in u for u in r["requests"]) and r["images"] == [0]
