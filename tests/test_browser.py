"""The report as a person meets it: a smoke batch's pages opened in a real headless Chromium (Debian's
chromium + chromium-driver, driven by Selenium), on the files the batch wrote."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
REQUIRED = os.environ.get("GAITLIB_REQUIRE_BROWSER") == "1"  # .ci/run sets it: in CI this test runs, never skips


@pytest.fixture(scope="module")
def browser():
    if not (Path(CHROMIUM).is_file() and Path(CHROMEDRIVER).is_file()):
        message = ("Debian's chromium and chromium-driver are not installed "
                   "(apt-get install chromium chromium-driver; .ci/run and `make browser` do it)")
        if REQUIRED:
            pytest.fail(message)
        pytest.skip(message)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # No network beyond loopback here: keep Chromium from trying to phone home at start.
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic", "--window-size=1280,900", "--allow-file-access-from-files"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def open_page(driver, path: Path) -> list[dict]:
    driver.get(path.as_uri())
    driver.execute_script("return document.readyState")
    return [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]


def check_page(driver, path: Path) -> None:
    errors = open_page(driver, path)
    assert errors == [], f"{path.name}: console errors {errors}"
    images = driver.execute_script(
        "return Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.alt, i.src.slice(0, 40)])")
    assert images, f"{path.name}: no images"
    for complete, width, alt, src in images:
        assert complete and width > 0, f"{path.name}: image {src} did not decode"
        assert alt.strip(), f"{path.name}: image {src} has no alt text"
    for href in driver.execute_script("return Array.from(document.links).map(a => a.href)"):
        parsed = urlparse(href)
        if parsed.scheme == "file":
            target = Path(unquote(parsed.path))
            assert target.is_file(), f"{path.name}: link {href} points to no file"
            assert path.parent in target.parents or target.parent == path.parent, f"{href} leaves the folder"
        else:
            assert parsed.scheme in ("", "about") or href.startswith(path.as_uri() + "#"), f"external link {href}"


def test_report_in_a_real_browser(smoke_batch, browser):
    out, _ = smoke_batch
    reports = out / "reports"
    index = reports / "index.html"
    assert index.stat().st_size < 3_000_000
    check_page(browser, index)
    # Readable at 1280 px: nothing wider than the window (wide tables scroll inside themselves).
    assert browser.execute_script("return document.documentElement.scrollWidth") <= 1280
    first_screen = browser.execute_script("return document.body.innerText.slice(0, 3000)")
    assert "SYNTHETIC DATA" in first_screen and "Summary" in first_screen and "profile" in first_screen
    browser.save_screenshot(str(reports / "index.png"))
    assert (reports / "index.png").stat().st_size > 10_000
    pages = ["data.html", "runs-case1-dnn-proposed.html"]
    for name in pages:
        check_page(browser, reports / name)
