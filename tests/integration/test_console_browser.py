"""The operator console in a real headless Chromium, against the whole stack.

Debian's ``chromium`` driven by ``chromium-driver`` through Selenium (no browser is
downloaded; ``.ci/run`` installs both). The five services and ``amber console`` (uvicorn
on loopback) run as real processes. From the page: start a one-wall mission, watch the
progress and the wall heatmap fill, cancel it, then open the mission's report.html and
check every figure renders. Screenshots go to ``$AMBER_SCREENSHOTS`` (default: the
test's temporary folder).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import ROOT, Stack, free_port

SERVICES = ("sim", "localization", "base_planner", "arm_planner", "scan_mission")
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
MISSION_ID = "web1"
#: Wall seconds for the first readings of the mission at rtf 4 on a loaded 2-core machine.
MISSION_TIMEOUT_S = 600.0


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    """A headless Chromium session (Selenium)."""
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.fail("needs Debian's chromium and chromium-driver (apt-get install; see .ci/run)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--window-size=1400,1000",
        f"--user-data-dir={tmp_path / 'chromium'}",
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture
def screenshots(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("AMBER_SCREENSHOTS", tmp_path / "screenshots"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def wait_for(condition: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``condition`` (wall clock) until it returns something truthy."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.25)  # poll interval of the page state, not a wait for an outcome


def text_of(driver: Any, element_id: str) -> str:
    from selenium.webdriver.common.by import By

    return str(driver.find_element(By.ID, element_id).text)


def start_console(stack: Stack, port: int, log_path: Path) -> subprocess.Popen[bytes]:
    with log_path.open("wb") as log_file:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "amber.cli",
                "console",
                "--port",
                str(port),
                "--connect",
                stack.endpoint,
                "--robot",
                stack.keys.robot,
            ],
            cwd=ROOT,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )


def test_mission_from_the_console_page(
    stack: Stack, browser: Any, screenshots: Path, tmp_path: Path
) -> None:
    from selenium.webdriver.common.by import By

    results = tmp_path / "results"
    stack.start("sim", "--world", "worlds/default_room.toml", "--rtf", "4")
    stack.start(
        "localization", "--map", "maps/default_room.yaml", "--initial-pose", "3", "2.5", "0"
    )
    stack.start("base_planner", "--map", "maps/default_room.yaml")
    stack.start("arm_planner")
    stack.start("scan_mission", "--results-dir", str(results))
    port = free_port()
    log_path = tmp_path / "console.log"
    console = start_console(stack, port, log_path)
    try:
        for service in SERVICES:
            stack.wait_alive(service, timeout=120)
        url = f"http://127.0.0.1:{port}/"

        def page_loads() -> bool:
            assert console.poll() is None, log_path.read_text()[-3000:]
            try:
                browser.get(url)
            except Exception:  # the server is not listening yet
                return False
            return "operator console" in browser.title

        wait_for(page_loads, 60, "the console page")
        wait_for(lambda: text_of(browser, "connection") == "live", 30, "the live WebSocket")
        # The map arrives over the bus, then the base pose on it.
        wait_for(
            lambda: browser.execute_script("return state.map !== null && state.pose !== null"),
            60,
            "map and pose",
        )

        # Start a one-wall mission from the form.
        for element_id, value in (
            ("spec-walls", "1"),
            ("spec-spacing", "0.3"),
            ("spec-heights", "0.9"),
            ("spec-dwell", "1.0"),
            ("spec-id", MISSION_ID),
        ):
            field = browser.find_element(By.ID, element_id)
            field.clear()
            field.send_keys(value)
        browser.find_element(By.ID, "start-button").click()
        wait_for(
            lambda: f"mission {MISSION_ID} accepted" in text_of(browser, "message"), 60, "accept"
        )
        wait_for(
            lambda: browser.find_elements(By.CSS_SELECTOR, f'tr[data-mission="{MISSION_ID}"]'),
            30,
            "the mission in the list",
        )

        # Progress updates arrive while it runs; the wall's heatmap fills.
        # Points that end unreachable or skipped count as done but leave no reading,
        # so the heatmap is checked against the measured count, not the done count.
        def measured() -> int:
            count = browser.find_element(By.ID, "progress-counts").get_attribute("data-measured")
            return int(count or 0)

        wait_for(lambda: text_of(browser, "progress-text").startswith(MISSION_ID), 60, "progress")
        first = text_of(browser, "progress-text")
        wait_for(lambda: measured() >= 1, MISSION_TIMEOUT_S, "a first reading")
        wait_for(lambda: measured() >= 3, MISSION_TIMEOUT_S, "three readings")
        assert text_of(browser, "progress-text") != first or measured() >= 3

        def heatmap_measured() -> int:
            figures = browser.find_elements(By.CSS_SELECTOR, '#heatmaps [data-wall="1"]')
            return int(figures[0].get_attribute("data-measured") or 0) if figures else 0

        # The heatmap redraws on the next animation frame after the readings arrive.
        wait_for(lambda: heatmap_measured() >= 3, 30, "three measured cells in the wall 1 heatmap")
        canvas_pixels = browser.execute_script(
            "const c = document.querySelector('#heatmaps [data-wall=\"1\"] canvas');"
            "const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
            "let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;"
        )
        assert canvas_pixels > 1000  # cells drawn, not an empty canvas
        browser.save_screenshot(str(screenshots / "console_running.png"))

        # Cancel from the page; the mission ends canceled and its report is written.
        row = browser.find_element(By.CSS_SELECTOR, f'tr[data-mission="{MISSION_ID}"]')
        row.find_element(By.CSS_SELECTOR, "button.action-cancel").click()
        wait_for(
            lambda: (
                browser.find_element(By.ID, "progress-text").get_attribute("data-state")
                == "canceled"
            ),
            120,
            "the canceled state",
        )
        report = results / MISSION_ID / "report.html"
        wait_for(report.is_file, 120, "report.html")
        browser.save_screenshot(str(screenshots / "console_canceled.png"))
    finally:
        if console.poll() is None:
            os.killpg(console.pid, signal.SIGTERM)
            console.wait(15)

    # The report renders in the browser with every figure, from the file alone.
    copy = tmp_path / "report_only" / "report.html"
    copy.parent.mkdir()
    shutil.copy(report, copy)  # nothing beside it: every figure must be embedded
    browser.get(copy.as_uri())
    images = browser.find_elements(By.TAG_NAME, "img")
    assert len(images) >= 2  # the top view and the wall 1 heatmap
    wait_for(
        lambda: all(
            browser.execute_script("return arguments[0].complete && arguments[0].naturalWidth", i)
            for i in images
        ),
        30,
        "the report's figures",
    )
    for section in ("sources", "top-view", "heatmaps", "coverage", "time-budget", "spec"):
        assert browser.find_elements(By.ID, section), section
    browser.save_screenshot(str(screenshots / "report.png"))
    assert console.returncode == 0, log_path.read_text()[-3000:]
