"""The live fleet page end to end: a fake monitor feeds the sink, headless Chromium shows the fleet updating live."""

from __future__ import annotations

import time

import pytest

from skydrift.live.web import FleetWebSink

from .conftest import open_page, severe_console
from .fleet_producer import FakeFleet


@pytest.fixture
def fleet():
    sink = FleetWebSink("127.0.0.1", 0, min_interval_s=0.1)
    producer = FakeFleet(sink, n=3, period_s=0.1).start()
    yield sink, producer
    producer.stop()
    sink.close()


def _wait_for(driver, script, timeout_s=20.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = driver.execute_script(script)
        if v:
            return v
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for: {script}")


def _samples(driver, sysid):
    return int(driver.execute_script(f"return document.querySelector('#vehicle-{sysid} .samples').textContent"))


def test_fleet_page_updates_live(browser, fleet):
    sink, producer = fleet
    open_page(browser, sink.url)
    _wait_for(browser, "return document.querySelectorAll('#vehicles tr[data-sysid]').length === 3")
    assert browser.execute_script("return document.getElementById('conn').textContent") == "live"
    first = _samples(browser, 1)
    _wait_for(browser, f"return +document.querySelector('#vehicle-1 .samples').textContent > {first}")
    # vehicle 3 shows why it is not scored yet, then scores
    _wait_for(browser, "return document.querySelector('#vehicle-3').dataset.state === 'nominal'")
    # vehicle 2 drifts into a warning: state badge, last warning in a pilot's words, event list
    _wait_for(browser, "return document.querySelector('#vehicle-2').dataset.state === 'warning'")
    row = _wait_for(browser, "const r = document.querySelector('#vehicle-2');"
                             " return r.textContent.includes('land soon') && r.textContent")
    assert "skydrift: IMU/attitude inconsistency - land soon" in row
    assert "attitude" in row and "SD " in row
    ratio = float(browser.execute_script("return document.querySelector('#vehicle-2 td[data-ratio]').dataset.ratio"))
    assert ratio > 1.0
    events = browser.execute_script("return document.getElementById('events').textContent")
    assert "#2  warning: skydrift: IMU/attitude inconsistency - land soon" in events and "link_up" in events
    # the other vehicles are untouched
    assert browser.execute_script("return document.querySelector('#vehicle-1').dataset.state") == "nominal"
    assert "none" in browser.execute_script("return document.querySelector('#vehicle-1').textContent")
    assert severe_console(browser) == []


def test_fleet_page_says_when_the_monitor_is_gone(browser, fleet):
    sink, producer = fleet
    open_page(browser, sink.url)
    _wait_for(browser, "return document.querySelectorAll('#vehicles tr[data-sysid]').length === 3")
    producer.stop()
    sink.close()
    _wait_for(browser, "return document.getElementById('conn').className === 'lost'")
    # the console's net::ERR_CONNECTION_REFUSED of the reconnect attempts is expected; nothing else
    assert [e for e in severe_console(browser) if "ERR_CONNECTION_REFUSED" not in e and "/events" not in e] == []
