"""The HTML report draws in headless Chromium without script errors, its plots on one linked time axis."""

from __future__ import annotations

import time

import pytest

from skydrift.detector import StabilityDriftDetector
from skydrift.report import write_html

from .conftest import open_page, severe_console
from .flights import make_log, synthetic_profile


@pytest.fixture(scope="module")
def report_page(tmp_path_factory):
    profile = synthetic_profile()
    data = make_log()
    # the synthetic attack drifts the velocity estimate: the paper rule warns on it (the default rule reports it)
    result = StabilityDriftDetector(profile, rule="paper").run(data.samples)
    assert result.warnings
    return write_html(tmp_path_factory.mktemp("report") / "report.html", data=data, result=result,
                      persistence_s=profile.min_duration_s, summary={"log": "synthetic"})


def _wait(driver, script, timeout_s=30.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = driver.execute_script(script)
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for: {script}")


def test_report_renders_without_errors_and_axes_are_linked(browser, report_page):
    open_page(browser, report_page.as_uri())
    n = _wait(browser, "return window.Bokeh && Bokeh.documents.length && Bokeh.documents[0].roots().length"
                       " && Object.keys(Bokeh.index).length")
    assert n >= 1
    errors = severe_console(browser)
    assert errors == [], errors
    # every plot shares one x range: zooming one zooms all
    ids = browser.execute_script(
        "const plots = Bokeh.documents[0].all_models ? [...Bokeh.documents[0].all_models]"
        ".filter(m => m.type === 'Figure' || m.constructor.__name__ === 'Figure') : [];"
        "return plots.map(p => p.x_range.id);")
    assert len(ids) >= 5 and len(set(ids)) == 1, ids
    # drawn: canvases exist inside the plots' shadow roots
    canvases = browser.execute_script(
        "let n = 0; const walk = r => { for (const e of r.querySelectorAll('*')) { if (e.tagName === 'CANVAS') n++;"
        " if (e.shadowRoot) walk(e.shadowRoot); } }; walk(document); return n;")
    assert canvases >= 5
    text = browser.execute_script(
        "let t = ''; const walk = r => { for (const e of r.querySelectorAll('*')) {"
        " if (e.classList && e.classList.contains('headline')) t += e.textContent; if (e.shadowRoot) walk(e.shadowRoot); } };"
        " walk(document); return t;")
    assert text.startswith("Warned at t = "), text
