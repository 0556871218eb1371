"""The replay in a real browser: headless Chromium renders the exported page, and it moves.

Needs the Debian packages ``chromium`` and ``chromium-driver``. Without them these tests fail
when the environment variable ``CI`` is set, and are skipped otherwise. Screenshots are written
to ``artifacts/viewer/``.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Iterator
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from io import BytesIO
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from adaptive_ctrl.model.arm import load_arm
from adaptive_ctrl.viz.viewer import LiveView, export_html

pytestmark = pytest.mark.browser

CHROMIUM = Path(os.environ.get("CHROMIUM_BINARY", "/usr/bin/chromium"))
CHROMEDRIVER = Path(os.environ.get("CHROMEDRIVER", "/usr/bin/chromedriver"))
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "viewer"
#: Headless Chromium with software WebGL (SwiftShader through ANGLE), no GPU and no network
#: but localhost: every host name resolves to nothing, so a page that fetched anything from
#: the internet would log an error.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--window-size=1280,800",
    "--force-device-scale-factor=1",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
)


def _require(what: str) -> None:
    message = (
        f"the browser tests need {what}; install the Debian packages with "
        "'apt-get install -y chromium chromium-driver' (or set CHROMIUM_BINARY and CHROMEDRIVER)."
    )
    if os.environ.get("CI"):
        pytest.fail(message, pytrace=False)
    pytest.skip(message)


# -- fixtures --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser(tmp_path_factory) -> Iterator[Any]:
    """One headless Chromium, driven by selenium, for the whole module."""
    for path in (CHROMIUM, CHROMEDRIVER):
        if not path.is_file():
            _require(f"headless Chromium, but {path} does not exist")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _require("selenium (pip install selenium)")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))
    driver.set_page_load_timeout(120)
    driver.set_script_timeout(30)
    yield driver
    driver.quit()


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: Any) -> None:
        pass


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Iterator[SimpleNamespace]:
    """A static file server on localhost for the exported pages."""
    root = tmp_path_factory.mktemp("site")
    server = ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(_QuietHandler, directory=str(root))
    )
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield SimpleNamespace(root=root, url=f"http://127.0.0.1:{server.server_port}")
    server.shutdown()
    server.server_close()
    thread.join()


# -- driving the page ------------------------------------------------------------------------
def severe_messages(driver: Any) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def wait_frames(driver: Any) -> None:
    """Let the page render two animation frames."""
    driver.execute_async_script(
        "var done = arguments[arguments.length - 1];"
        "requestAnimationFrame(function () { requestAnimationFrame(function () { done(1); }); });"
    )


def check_webgl(driver: Any) -> None:
    ok = driver.execute_script(
        "var gl = viewer.renderer.getContext(); return !!gl && !gl.isContextLost();"
    )
    assert ok, (
        "no WebGL context in headless Chromium; it needs --use-angle=swiftshader "
        "--enable-unsafe-swiftshader"
    )


def canvas_pixels(driver: Any) -> np.ndarray:
    """A screenshot of the 3-D canvas, (H, W, 3) uint8."""
    from PIL import Image

    wait_frames(driver)
    left, top, width, height = driver.execute_script(
        "var r = viewer.renderer.domElement.getBoundingClientRect();"
        "return [r.left, r.top, r.width, r.height];"
    )
    image = Image.open(BytesIO(driver.get_screenshot_as_png())).convert("RGB")
    box = (int(left), int(top), int(left + width), int(top + height))
    return np.asarray(image.crop(box))


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels whose colour differs noticeably between two screenshots."""
    assert a.shape == b.shape
    return float(np.mean(np.abs(a.astype(int) - b.astype(int)).sum(axis=2) > 40))


def distinct_colours(a: np.ndarray) -> int:
    return int(np.unique(a.reshape(-1, 3) // 8, axis=0).shape[0])


def set_visible(driver: Any, path: str, visible: bool) -> None:
    driver.execute_script(
        "viewer.set_property(arguments[0].split('/').filter(Boolean), 'visible', arguments[1]);"
        "viewer.set_dirty();",
        path,
        visible,
    )


def save(name: str, pixels: np.ndarray) -> Path:
    from PIL import Image

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / name
    Image.fromarray(pixels).save(path)
    print(f"screenshot: {path}")
    return path


def fetched_urls(driver: Any) -> list[str]:
    return driver.execute_script(
        "return performance.getEntriesByType('resource').map(function (e) { return e.name; });"
    )


def check_replay(driver: Any, url: str, name: str, taus: tuple[float, float]) -> None:
    """Load an exported page; check it renders the arm and ghost, and that it moves."""
    driver.get(url)
    assert driver.execute_script("return !!window.adaptiveCtrl;"), "the page did not start"
    check_webgl(driver)
    shots = {}
    for tau in taus:
        driver.execute_script("window.adaptiveCtrl.seek(arguments[0]);", tau)
        shots[tau] = canvas_pixels(driver)
        save(f"{name}_t{tau:.2f}.png", shots[tau])
    first, second = (shots[tau] for tau in taus)
    set_visible(driver, "/meshcat/adaptive_ctrl/ghost", False)
    no_ghost = canvas_pixels(driver)
    set_visible(driver, "/meshcat/adaptive_ctrl", False)
    background = canvas_pixels(driver)
    save(f"{name}_background.png", background)
    set_visible(driver, "/meshcat/adaptive_ctrl", True)
    set_visible(driver, "/meshcat/adaptive_ctrl/ghost", True)

    arm_share = changed(second, background)
    ghost_share = changed(second, no_ghost)
    moved = changed(first, second)
    print(f"{name}: arm {arm_share:.3f}, ghost {ghost_share:.3f}, moved {moved:.3f} of the canvas")
    assert distinct_colours(second) > 300, "the canvas is (nearly) blank"
    assert arm_share > 0.01, "the arm covers almost nothing of the canvas"
    assert ghost_share > 0.005, "the ghost is not drawn"
    assert moved > 0.01, "seeking the animation did not move the arm"
    origin = url.rsplit("/", 1)[0]
    external = [u for u in fetched_urls(driver) if not u.startswith((origin, "data:", "blob:"))]
    assert external == []
    assert severe_messages(driver) == []


# -- tests -----------------------------------------------------------------------------------
def test_paper_arm_replay_renders_and_moves(browser, site):
    """The paper arm's page draws the arm and its ghost, and seeking moves them."""
    t = np.linspace(0.0, 2.0 * np.pi, 189)
    q = np.column_stack([1.0 + 0.3 * np.sin(t), 0.5 + 0.3 * np.cos(t)])
    q_d = np.column_stack([1.0 + 0.3 * np.sin(t + 0.4), 0.5 + 0.3 * np.cos(t + 0.4)])
    path = export_html(
        site.root / "paper_2dof.html",
        arm="paper_2dof",
        t=t,
        q=q,
        q_d=q_d,
        overlays={"q": q, "q_d": q_d},
    )
    check_replay(browser, f"{site.url}/{path.name}", "paper_2dof", (1.5, 4.7))


def test_panda_replay_renders_meshes_and_moves(browser, site):
    """The panda's page draws its meshes and a ghost, and seeking moves them."""
    t = np.linspace(0.0, 3.0, 151)
    q0 = np.array([0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8])
    wave = np.array([0.8, 0.4, 0.3, 0.4, 0.5, 0.3, 0.6])
    q = q0 + np.sin(2.0 * t)[:, None] * wave
    q_d = q0 + np.sin(2.0 * t + 0.3)[:, None] * wave
    path = export_html(site.root / "panda.html", arm=load_arm("panda"), t=t, q=q, q_d=q_d)
    check_replay(browser, f"{site.url}/{path.name}", "panda", (0.75, 2.35))


def test_live_view_streams_to_the_browser(browser):
    """A browser on the live view's page sees each update move the arm."""

    def link2_position() -> Any:
        return browser.execute_script(
            "var n = viewer.scene_tree;"
            "var path = ['meshcat', 'adaptive_ctrl', 'robot', 'visuals', 'link2_0', '<object>'];"
            "for (var i = 0; i < path.length; i++) {"
            "  n = n.children[path[i]]; if (!n) { return null; } }"
            "return n.object.type === 'Mesh' ?"
            "  n.object.parent.position.toArray() : null;"
        )

    with LiveView("paper_2dof") as live:
        live.update(0.0, [1.0, 0.5], [1.1, 0.6])
        browser.get(live.url)
        check_webgl(browser)
        deadline = time.monotonic() + 20.0
        while link2_position() is None:
            assert time.monotonic() < deadline, "the live page never received the arm"
            time.sleep(0.05)
        before_position = link2_position()
        before = canvas_pixels(browser)
        save("live_paper_2dof_before.png", before)
        live.update(1.0, [-0.6, 1.2], [-0.5, 1.3])
        deadline = time.monotonic() + 10.0
        while link2_position() == before_position:
            assert time.monotonic() < deadline, "the update never reached the live page"
            time.sleep(0.02)
        after = canvas_pixels(browser)
        save("live_paper_2dof_after.png", after)
        moved = changed(before, after)
        print(f"live: moved {moved:.3f} of the canvas")
        assert moved > 0.003
        # meshcat's own page has no icon: its server answers /favicon.ico with 404.
        errors = [m for m in severe_messages(browser) if "/favicon.ico" not in m]
        assert errors == []
