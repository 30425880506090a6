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


VOILA_CDN_STYLES = ("cdn.jsdelivr.net/npm/@fortawesome/", "cdn.jsdelivr.net/npm/font-awesome@")


def _free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture
def explorer_server(smoke_batch, tmp_path, child_processes):
    """``make explore``'s Voila (its config: a kernel preheated before the page is asked for) on a private copy of the
    smoke batch, on loopback; stopped, with its kernels, when the test ends."""
    import signal
    import subprocess
    import sys
    import time
    import urllib.request

    from conftest import REPO, copy_outputs

    out = copy_outputs(smoke_batch[0], tmp_path / "outputs")
    port = _free_port()
    log = open(tmp_path / "voila.log", "w")
    env = {**os.environ, "GAITLIB_EXPLORE_OUTPUT": str(out),
           "JUPYTER_CONFIG_PATH": str(REPO / "notebooks" / "explore-config")}  # as make explore sets it
    voila = Path(sys.executable).with_name("voila")
    server = subprocess.Popen([str(voila), "notebooks/07_explore.ipynb", "--no-browser", f"--port={port}",
                               "--Voila.ip=127.0.0.1", "--show_tracebacks=True"], cwd=REPO, env=env, stdout=log,
                              stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}/"
    try:
        for _ in range(120):
            try:
                urllib.request.urlopen(url + "api/kernelspecs", timeout=2)  # up: Voila answers without a kernel
                break
            except OSError:
                if server.poll() is not None:
                    raise RuntimeError((tmp_path / "voila.log").read_text()[-3000:]) from None
                time.sleep(0.5)
        yield url, out, tmp_path / "voila.log"
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
        log.close()


FIRST_VIEW_S = 20.0  # generous: the page opens in 5-11 s on a loaded 2-core machine (docs/explore.md), was 25-32 s


def test_explorer_in_a_real_browser(explorer_server, browser, tmp_path):
    """The explorer as a person meets it: served by Voila, opened in Chromium, its first view within FIRST_VIEW_S of
    the request, and nothing written by opening it; moving the speed slider and choosing another model redraw the
    figure, and the title names what is drawn."""
    import time

    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select, WebDriverWait

    url, out, log = explorer_server
    requested = time.perf_counter()
    browser.get(url)

    def title() -> str:
        """The drawn title; '' while the widget is being replaced (a redraw renders a new element)."""
        try:
            found = browser.find_elements(By.CSS_SELECTOR, ".explore-title")
            return found[0].text if found else ""
        except StaleElementReferenceException:
            return ""

    def image() -> str:
        try:
            return browser.find_element(By.CSS_SELECTOR, ".explore-image").get_attribute("src")
        except StaleElementReferenceException:
            return ""

    try:
        WebDriverWait(browser, 300).until(lambda _: "m/s" in title())
    except Exception:
        raise AssertionError(f"the explorer never drew; Voila's log:\n{log.read_text()[-3000:]}") from None
    first_title, first_image = title(), WebDriverWait(browser, 30).until(lambda _: image())
    first_view = time.perf_counter() - requested
    print(f"explorer: first view {first_view:.1f} s after the request")
    assert first_view < FIRST_VIEW_S, f"the first view took {first_view:.1f} s (bound {FIRST_VIEW_S:.0f} s)"
    assert "1.00 m/s" in first_title and first_image.startswith("blob:"), first_title
    page = browser.execute_script("return document.body.innerText")
    assert "saved" not in page and "headless" not in page, "the headless run's cell shows on the served page"
    assert not (out / "explore").exists(), "opening the page wrote files"
    handle = browser.find_element(By.CSS_SELECTOR, ".explore-speed .noUi-handle")
    handle.click()
    for _ in range(3):
        handle.send_keys(Keys.ARROW_RIGHT)
    WebDriverWait(browser, 60).until(lambda _: "1.03 m/s" in title())
    WebDriverWait(browser, 30).until(lambda _: image() not in ("", first_image))
    readout = browser.find_element(By.CSS_SELECTOR, ".explore-speed .widget-readout").text
    shown = WebDriverWait(browser, 30).until(lambda _: title())
    assert readout == "1.03" and "(+0.03 m/s" not in shown and "-0.03 m/s" in shown, (readout, shown)
    model = Select(browser.find_element(By.CSS_SELECTOR, ".explore-model select"))
    before_model = WebDriverWait(browser, 30).until(lambda _: title())
    before_image = WebDriverWait(browser, 30).until(lambda _: image())
    other = next(o.text for o in model.options if o.text != model.first_selected_option.text)
    model.select_by_visible_text(other)
    WebDriverWait(browser, 60).until(lambda _: title().startswith(other))
    WebDriverWait(browser, 30).until(lambda _: image() not in ("", before_image))
    shown = WebDriverWait(browser, 30).until(lambda _: title())
    assert shown != before_model and "1.03 m/s" in shown
    # Voila's own page template links Font Awesome from a CDN, which a machine off the internet cannot reach: the
    # explorer uses no icon, so that is the one error allowed; any other (a widget's, ours) fails the test.
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE" and "favicon" not in e["message"]
              and not any(cdn in e["message"] for cdn in VOILA_CDN_STYLES)]
    assert errors == [], errors
    assert not (out / "explore").exists(), "moving a slider or choosing a model wrote files"
    shot = tmp_path / "explorer.png"
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 20_000
