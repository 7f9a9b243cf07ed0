"""The view's page in a real browser: headless Chromium (Debian's ``chromium`` package, driven
by Playwright over the DevTools protocol; nothing is downloaded) against a running ``armsm
pick --view`` on the simulator. The page must show the current state, follow it through a
cycle started with the page's own green button, show a non-empty camera image and the
diagram with the current state highlighted. The screenshot is written to ``.test-output/``
(and its path printed). Skipped where no Chromium is installed, except in CI
(``CI=true``), where ``.ci/run`` installs it and a missing browser fails."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("browser")]

OUTPUT = ROOT / ".test-output"


def chromium() -> str:
    for name in (os.environ.get("ARMSM_CHROMIUM"), "chromium", "chromium-browser"):
        if name and shutil.which(name):
            return shutil.which(name)
    if os.environ.get("CI"):
        pytest.fail("no Chromium in CI: .ci/run should have installed Debian's chromium")
    pytest.skip("no Chromium installed (apt-get install chromium)")


def start(*args: str) -> tuple[subprocess.Popen, str]:
    """An ``armsm`` process and the view URL it printed."""
    armsm = Path(sys.executable).with_name("armsm")
    proc = subprocess.Popen([str(armsm), *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line and proc.poll() is not None:
            break
        m = re.match(r"view: (\S+)", line)
        if m:
            return proc, m.group(1)
    proc.kill()
    raise AssertionError(f"no view address from armsm {' '.join(args)}: "
                         f"{proc.stderr.read()[-2000:]}")


def test_the_page_shows_a_pick_run_live(request):
    exe = chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    proc, url = start("pick", "--view", "127.0.0.1:0", "--speed", "3", "--max-time", "120")
    OUTPUT.mkdir(exist_ok=True)
    shot = OUTPUT / "view-pick.png"
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe,
                                        args=["--no-sandbox", "--disable-gpu"])
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(url)
            page.wait_for_function("document.body.dataset.connected === 'yes'",
                                   timeout=20000)
            page.wait_for_function("document.getElementById('state').textContent "
                                   "=== 'waiting'", timeout=20000)
            assert page.text_content("#machine-name") == "pick"
            # the diagram, with the current state highlighted
            page.wait_for_selector("#diagram svg", timeout=20000)
            current = page.eval_on_selector_all("#diagram .current", "els => els.map(e => e.id)")
            assert current == ["state:waiting"]
            # the page's own control starts the cycle; the page follows it
            page.click("#control-green")
            page.wait_for_function("document.getElementById('state').textContent"
                                   ".startsWith('executing')", timeout=20000)
            page.wait_for_function("window.armsmView.frames >= 1", timeout=30000)
            width = page.eval_on_selector("#camera", "img => img.naturalWidth")
            assert width == 640
            # a non-empty image: not one flat colour
            spread = page.evaluate("""() => {
                const img = document.getElementById('camera');
                const c = document.createElement('canvas');
                c.width = img.naturalWidth; c.height = img.naturalHeight;
                const g = c.getContext('2d'); g.drawImage(img, 0, 0);
                const d = g.getImageData(0, 0, c.width, c.height).data;
                let lo = 255, hi = 0;
                for (let i = 0; i < d.length; i += 4 * 97) {
                  lo = Math.min(lo, d[i]); hi = Math.max(hi, d[i]); }
                return hi - lo; }""")
            assert spread > 50
            page.wait_for_function("Number(document.getElementById('placed').textContent) >= 1",
                                   timeout=30000)
            current = page.eval_on_selector_all("#diagram .current", "els => els.map(e => e.id)")
            assert current and all(c.startswith("state:") for c in current)
            page.screenshot(path=str(shot))
            # through the whole cycle: back to waiting with every brick placed
            page.wait_for_function("document.getElementById('placed').textContent === '3' && "
                                   "document.getElementById('state').textContent === 'waiting'",
                                   timeout=90000)
            states = page.evaluate("window.armsmView.events.filter(e => e.kind === "
                                   "'transition').map(e => e.to)")
            assert states[0] == "perceiving" and "homing" in states
            latency = page.evaluate("window.armsmView.latencyMs")
            browser.close()
    finally:
        proc.wait(60)
    assert proc.returncode == 0, proc.stderr.read()[-2000:]
    assert shot.stat().st_size > 10_000
    request.node.user_properties.append(("screenshot", str(shot)))
    print(f"screenshot: {shot}; status latency ms (last): {latency[-5:]}")


def test_controls_from_the_page_are_refused_from_another_origin():
    """A page of another site (a second server on another port) cannot post a control: the
    browser sends its Origin, which the view refuses."""
    exe = chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    proc, url = start("pick", "--view", "127.0.0.1:0", "--max-time", "60")
    other = subprocess.Popen([sys.executable, "-m", "http.server", "0", "--bind", "127.0.0.1"],
                             cwd=Path(__file__).parent, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        line = other.stdout.readline()
        port = re.search(r"port (\d+)", line).group(1)
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=["--no-sandbox"])
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{port}/")
            result = page.evaluate("""async (url) => {
                try {
                  const r = await fetch(url + 'api/control', {method: 'POST',
                      headers: {'Content-Type': 'application/json'},
                      body: JSON.stringify({action: 'green'})});
                  return r.status;
                } catch (e) { return 'blocked'; } }""", url)
            assert result in (403, "blocked")
            page.goto(url)
            page.wait_for_function("document.getElementById('state').textContent "
                                   "=== 'waiting'", timeout=20000)
            time.sleep(0.5)
            assert page.text_content("#state") == "waiting"
            browser.close()
    finally:
        other.kill()
        proc.kill()
        proc.wait(10)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_page_of_a_cell_shows_the_arm_and_its_green_starts_it():
    """``armsm view --bus`` and ``armsm pick --bus`` as separate processes on a zenoh cell
    (loopback): the page shows the arm's state and presence, and its green (published as an
    operator) starts the arm."""
    exe = chromium()
    sync_api = pytest.importorskip("playwright.sync_api")
    pytest.importorskip("zenoh")
    port = free_port()
    uri = f"zenoh://v{port}?hub=tcp/127.0.0.1:{port}"
    armsm = Path(sys.executable).with_name("armsm")
    arm = subprocess.Popen([str(armsm), "pick", "--bus", uri, "--max-time", "120"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    view, url = start("view", "--bus", uri, "--listen", "127.0.0.1:0", "--max-time", "120")
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(url)
            page.wait_for_function("document.getElementById('machine-name').textContent "
                                   "=== 'pick'", timeout=60000)
            page.wait_for_function("document.getElementById('state').textContent "
                                   "=== 'waiting'", timeout=30000)
            page.wait_for_function("document.getElementById('presence').textContent"
                                   ".includes('arm')", timeout=30000)
            page.wait_for_selector("#diagram svg", timeout=20000)
            page.click("#control-green")
            page.wait_for_function("!['waiting', '…'].includes(document.getElementById"
                                   "('state').textContent)", timeout=60000)
            page.wait_for_function("Number(document.getElementById('placed').textContent) >= 1",
                                   timeout=90000)
            OUTPUT.mkdir(exist_ok=True)
            page.screenshot(path=str(OUTPUT / "view-cell.png"))
            browser.close()
    finally:
        view.terminate()
        arm.terminate()
        view.wait(20)
        arm.wait(20)
