"""A real browser: JupyterLab opens notebook 01, runs it, and its explorer redraws on a slider change.

Needs headless Chromium (Debian package ``chromium``, at ``/usr/bin/chromium``) and the
``playwright`` Python package (only its client: the browser is the system's, never one that
``playwright install`` downloads). Skips with a message when either is missing. The JupyterLab
server runs on 127.0.0.1 on a free port, with a token, in a temporary root folder holding a copy
of the notebook; its kernels import this checkout's ``fishlab`` and run in fast mode.
"""

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = "01_averaged_fin_forces.ipynb"
CHROMIUM = os.environ.get("FISHLAB_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _requirements():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("browser test: the 'playwright' Python package is not installed (pip install playwright)")
    if not (os.path.exists(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        pytest.skip(f"browser test: no Chromium at {CHROMIUM} "
                    "(apt-get install chromium, or set FISHLAB_CHROMIUM)")
    if shutil.which("jupyter") is None and subprocess.run(
        [sys.executable, "-m", "jupyterlab", "--version"], capture_output=True
    ).returncode != 0:
        pytest.skip("browser test: JupyterLab is not installed")
    return sync_playwright


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def lab(tmp_path):
    """A JupyterLab server on 127.0.0.1 with a token; yields its base URL, token and playwright."""
    sync_playwright = _requirements()
    root = tmp_path / "lab"
    root.mkdir()
    shutil.copy(ROOT / "notebooks" / NOTEBOOK, root / NOTEBOOK)
    port, token = _free_port(), uuid.uuid4().hex
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
               FISHLAB_FAST="1", FISHLAB_RESULTS=str(tmp_path / "results"),
               JUPYTER_RUNTIME_DIR=str(tmp_path / "runtime"),
               JUPYTER_CONFIG_DIR=str(tmp_path / "config"))  # fmt: skip
    log = (tmp_path / "lab.log").open("w")
    cmd = [sys.executable, "-m", "jupyterlab", "--no-browser", "--ip=127.0.0.1", f"--port={port}",
           f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}",
           "--LabApp.extension_manager=readonly", "--LabApp.news_url=",
           # window.jupyterapp: the test runs JupyterLab's own commands by their ids, which stay
           # stable across releases (menu labels and accessible names do not)
           "--LabApp.expose_app_in_browser=True",
           "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"]  # fmt: skip
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-root")  # containers and CI run as root
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                log.flush()
                pytest.fail("JupyterLab did not start:\n" + (tmp_path / "lab.log").read_text()[-3000:])
            time.sleep(0.5)
        yield url, token, sync_playwright
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        log.close()


def test_notebook_01_explorer_responds_to_a_slider(lab, tmp_path):
    url, token, sync_playwright = lab
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(f"{url}/lab/tree/{NOTEBOOK}?token={token}", timeout=120_000)
            page.wait_for_selector(".jp-Notebook .jp-Cell", timeout=120_000)
            # the kernel is up and idle (the status bar reads "Python 3 (ipykernel) | Idle")
            page.wait_for_function("document.querySelector('#jp-main-statusbar')?.innerText.includes('Idle')",
                                   timeout=120_000)  # fmt: skip
            # Run All Cells by JupyterLab's command id (what Run > Run All Cells executes): menu
            # labels and accessible names change between minor releases, command ids do not
            page.wait_for_function(
                "window.jupyterapp && window.jupyterapp.commands.hasCommand('notebook:run-all-cells')"
                " && window.jupyterapp.commands.isEnabled('notebook:run-all-cells')", timeout=120_000)
            page.evaluate("window.jupyterapp.commands.execute('notebook:run-all-cells')")
            slider = page.locator(".widget-slider").filter(has_text="fin bias (deg)").first
            slider.wait_for(timeout=180_000)
            box = page.locator(".widget-vbox").filter(has=slider).first
            image = box.locator(".widget-output img").first
            image.wait_for(timeout=120_000)
            before = image.get_attribute("src")
            assert before and before.startswith("data:image/png")
            readout = slider.locator(".widget-readout")
            value_before = readout.inner_text().strip()
            # drag the slider's handle with the mouse, as a user would: to 80 % of the track
            handle = slider.locator(".noUi-handle").first
            track = slider.locator(".noUi-target").first
            handle.scroll_into_view_if_needed()
            hbox, tbox = handle.bounding_box(), track.bounding_box()
            assert hbox and tbox, "the slider's handle or track is not rendered"
            page.mouse.move(hbox["x"] + hbox["width"] / 2, hbox["y"] + hbox["height"] / 2)
            page.mouse.down()
            page.mouse.move(tbox["x"] + 0.8 * tbox["width"], hbox["y"] + hbox["height"] / 2, steps=12)
            page.mouse.up()
            page.wait_for_function(
                "([el, old]) => el.isConnected ? el.getAttribute('src') !== old : true",
                arg=[image.element_handle(), before], timeout=60_000,
            )
            after = box.locator(".widget-output img").first.get_attribute("src")
            assert after and after.startswith("data:image/png") and after != before
            value_after = readout.inner_text().strip()
            assert value_after != value_before, (value_before, value_after)
            page.screenshot(path=str(tmp_path / "after.png"))
        except Exception:
            page.screenshot(path=str(tmp_path / "failure.png"))
            print(f"screenshot of the failure: {tmp_path / 'failure.png'}")
            raise
        finally:
            browser.close()
