"""Regenerate the report and fleet-page screenshots in docs/img (not a test; needs chromium + chromedriver).

    PYTHONPATH=src:tests python -m browser.screenshots LOG PROFILE docs/img

LOG is a shared PX4 attack flight (e.g. hover_imu_bias_acc_x_01.tlog), PROFILE a profile
from ``skydrift calibrate`` on the hover nominal flights.  The fleet page is fed by the
fake producer of the browser tests (several vehicles, one drifting into a warning).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

from skydrift.detector import StabilityDriftDetector
from skydrift.live.web import FleetWebSink
from skydrift.profile import VehicleProfile
from skydrift.report import plot_report, write_html
from skydrift.alignment.logs import read_log

from .fleet_producer import FakeFleet


def _driver(width: int, height: int, profile_dir: str) -> webdriver.Chrome:
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--hide-scrollbars",
              f"--window-size={width},{height}", f"--user-data-dir={profile_dir}"):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(executable_path=shutil.which("chromedriver")), options=opts)


def main(log: str, profile_path: str, out_dir: str) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(log).name.split(".")[0]
    profile = VehicleProfile.load(profile_path)
    data = read_log(log)
    result = StabilityDriftDetector(profile).run(data.samples)
    plot_report(data, result, out / f"report_{stem}.png", persistence_s=profile.min_duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        page = write_html(Path(tmp) / "report.html", data=data, result=result, persistence_s=profile.min_duration_s,
                          summary={"log": Path(log).name, "profile": Path(profile_path).name, "threshold": result.threshold})
        d = _driver(1400, 2200, tmp + "/chromium")
        try:
            d.get(page.as_uri())
            time.sleep(4)
            d.set_window_size(1400, min(int(d.execute_script("return document.body.scrollHeight")) + 20, 2600))
            time.sleep(1)
            d.save_screenshot(str(out / f"report_html_{stem}.png"))
        finally:
            d.quit()
        sink = FleetWebSink("127.0.0.1", 0)
        fleet = FakeFleet(sink, n=4, period_s=0.1).start()
        d = _driver(1400, 620, tmp + "/chromium2")
        try:
            d.get(sink.url)
            time.sleep(5)
            d.save_screenshot(str(out / "fleet_page.png"))
        finally:
            d.quit()
            fleet.stop()
            sink.close()


if __name__ == "__main__":
    main(*sys.argv[1:4])
