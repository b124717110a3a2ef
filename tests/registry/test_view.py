"""The viewer page: ``recogpose track`` writes view.html, ``recogpose view`` writes it again, and
the page works in a real browser (headless Chromium through selenium and chromedriver).

The browser test loads the page of a tiny track (the tiny library and video of
tests/test_track_cli.py) from a file URL and checks that nothing is logged to the console as
an error, that the video and skeleton canvases are drawn, and that moving the timeline changes
the frame shown. It skips when Chromium, chromedriver or selenium is absent (``.ci/run``
installs them). ``python tests/registry/test_view.py PAGE PNG`` saves a screenshot of any page
(how docs/img/viewer.png was made, from the demo's page).
"""

from __future__ import annotations

import base64
import csv
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the shared CLI helpers live in tests/
from test_track_cli import GAP, N_EMPTY, N_PERSON, run_cli, tracked  # noqa: E402,F401 (tracked: a fixture)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
MARKER = ".recogpose-output.json"


def _marker_files(folder: Path) -> list[str]:
    return json.loads((folder / MARKER).read_text())["files"]


@pytest.fixture(scope="module")
def viewed(tracked):
    """The tiny track of tests/test_track_cli.py (its fixture ``tracked``), with its config."""
    assert tracked["res"].returncode == 0, tracked["res"].stderr
    return {**tracked, "cfg": tracked["out"].parent / "tiny.toml"}


def _page_data(page: Path) -> dict:
    text = page.read_text(encoding="utf-8")
    m = re.search(r'<script type="application/json" id="recogpose-data">(.*?)</script>', text, re.S)
    assert m, "no data block in the page"
    return json.loads(m.group(1))


def test_track_writes_a_self_contained_viewer_listed_in_the_marker(viewed):
    page = viewed["out"] / "view.html"
    assert page.is_file() and "view.html" in _marker_files(viewed["out"])
    text = page.read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text), "the page loads something from the network"
    assert "<script src" not in text and "<link" not in text
    data = _page_data(page)
    n = N_EMPTY + N_PERSON
    assert data["frames"] == list(range(n)) and data["fps"] == pytest.approx(15.0)
    assert data["images"]["frames"] == list(range(n)) and data["images"]["width"] == 160  # every frame, small video
    joints = np.frombuffer(base64.b64decode(data["joints"]), "<i2").reshape(n, 15, 3)
    doc = json.loads((viewed["out"] / "track.json").read_text())
    for f in doc["frames"]:
        if f["valid"]:
            assert np.allclose(joints[f["index"]] / 10.0, f["joints_3d"], atol=0.06)
        else:
            assert (joints[f["index"]] == -32768).all()
    names = {s["name"] for s in data["series"]}
    assert {"valid", "pool_size", "q_frame", "facing_deg"} <= names
    assert not any(s["group"] == "errors" for s in data["series"])  # no ground truth here
    assert page.stat().st_size < 1_000_000


def test_no_viewer_option(viewed, tmp_path):
    out = tmp_path / "out"
    res = run_cli("track", viewed["video"], "--library", viewed["lib"], "--out", out, "--config", viewed["cfg"],
                  "--quiet", "--no-viewer", "--no-overlay", "--max-frames", "24")
    assert res.returncode == 0, res.stderr
    assert not (out / "view.html").exists() and not (out / "overlay.mp4").exists()
    assert "view.html" not in _marker_files(out)


def test_view_rewrites_the_page_in_the_published_folder_with_the_errors(viewed, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(viewed["out"], out)
    (out / "view.html").unlink()
    # an evaluation beside the track, as `recogpose evaluate` writes it (its own marker)
    ev = out / "eval"
    ev.mkdir()
    with open(ev / "errors.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "valid", "error_2d_px", "error_3d_cm", "pa_mpjpe_cm", "facing_error_deg", "rotation_deg"])
        for i in range(N_EMPTY + N_PERSON):
            w.writerow([i, 1, 3.0 + i, 5.0 + i / 10, 4.0, 10.0, 0.0] if i >= N_EMPTY else [i, 0, "", "", "", "", 0.0])
    (ev / MARKER).write_text(json.dumps({"format": "recogpose-output", "command": "evaluate", "files": ["errors.csv"]}))
    res = run_cli("view", out)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(out / "view.html")
    assert "view.html" in _marker_files(out)
    errors = {s["name"]: s for s in _page_data(out / "view.html")["series"] if s["group"] == "errors"}
    assert set(errors) == {"error_2d_px", "error_3d_cm", "pa_mpjpe_cm", "facing_error_deg"}
    e2 = np.frombuffer(base64.b64decode(errors["error_2d_px"]["values"]), "<f4")
    assert np.isnan(e2[:N_EMPTY]).all() and e2[N_EMPTY + 1] == pytest.approx(3.0 + N_EMPTY + 1)
    # the folder is still recogpose's: --overwrite replaces it
    again = run_cli("track", viewed["video"], "--library", viewed["lib"], "--out", out, "--config",
                    viewed["cfg"], "--quiet", "--overwrite", "--max-frames", "22", "--no-overlay")
    assert again.returncode == 0, again.stderr


def test_view_elsewhere_and_refusals(viewed, tmp_path):
    page = tmp_path / "page.html"
    res = run_cli("view", viewed["out"], "--out", page, "--width", "80", "--max-images", "8")
    assert res.returncode == 0, res.stderr
    data = _page_data(page)
    assert data["images"]["width"] == 80 and len(data["images"]["frames"]) <= 8
    assert data["images"]["stride"] == 5  # 40 frames, 8 images
    assert run_cli("view", viewed["out"], "--out", page).returncode == 0  # its own page: replaced
    foreign = tmp_path / "notes.html"
    foreign.write_text("<p>mine</p>")
    refused = run_cli("view", viewed["out"], "--out", foreign)
    assert refused.returncode == 2 and foreign.read_text() == "<p>mine</p>"
    assert refused.stderr.startswith("recogpose: error:") and len(refused.stderr.strip().splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    bad = run_cli("view", empty)
    assert bad.returncode == 3, bad.stderr
    assert bad.stderr.strip().splitlines() == [bad.stderr.strip()] and "recogpose: error:" in bad.stderr
    assert "track.json" in bad.stderr and "Traceback" not in bad.stderr


# ------------------------------------------------------------------ headless Chromium

def _browser(tmp: Path, *, width: int = 1280, height: int = 1000):
    """A headless Chromium driven by chromedriver (no Selenium Manager, no network), or skip."""
    if not (Path(CHROMIUM).is_file() and Path(CHROMEDRIVER).is_file()):
        pytest.skip(f"headless browser test: Chromium ({CHROMIUM}) or chromedriver ({CHROMEDRIVER}) is not "
                    "installed (apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="headless browser test: selenium is not "
                                    "installed (pip install -e '.[test]')")
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_OFFLINE", "true")  # Selenium Manager, should anything call it, stays offline
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                f"--user-data-dir={tmp}", f"--window-size={width},{height}", "--hide-scrollbars"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)


_PIXELS = """
const c = document.getElementById(arguments[0]);
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let sum = 0, sq = 0, h = 0;
for (let i = 0; i < d.length; i += 4) {
  const g = d[i] + d[i + 1] + d[i + 2];
  sum += g; sq += g * g; h = (h * 31 + g) >>> 0;
}
const n = d.length / 4, mean = sum / n;
return {std: Math.sqrt(Math.max(0, sq / n - mean * mean)), hash: h, w: c.width, h: c.height};
"""


def _wait(driver, script: str, *args, timeout: float = 120.0):  # generous: CI machines are shared
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = driver.execute_script(script, *args)
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for: {script}")


def _load(driver, page: Path) -> None:
    driver.get(page.resolve().as_uri())
    _wait(driver, "return document.body.dataset.ready === '1' && document.body.dataset.videoFrame !== undefined")


def test_viewer_in_headless_chromium(viewed, tmp_path):
    driver = _browser(tmp_path / "profile")
    try:
        _load(driver, viewed["out"] / "view.html")
        video, skeleton = (driver.execute_script(_PIXELS, c) for c in ("video", "skeleton"))
        assert video["w"] == 160 and video["std"] > 5, video        # the frame image is drawn
        assert skeleton["std"] > 5, skeleton                        # grid and bones are drawn
        label = driver.find_element("id", "frame-label").text
        assert label.startswith(f"frame {N_EMPTY} ")                # opens at the first tracked frame
        assert "no pose" not in driver.execute_script("return document.body.innerText")
        # move the timeline as a user does: the slider's value, then its input event
        target = N_EMPTY + 8
        driver.execute_script("const s = document.getElementById('slider'); s.value = arguments[0];"
                              "s.dispatchEvent(new Event('input', {bubbles: true}));", target)
        _wait(driver, "return document.body.dataset.videoFrame === arguments[0]", str(target))
        label2 = driver.find_element("id", "frame-label").text
        assert label2.startswith(f"frame {target} ") and f"{target / 15:.2f} s" in label2
        video2, skeleton2 = (driver.execute_script(_PIXELS, c) for c in ("video", "skeleton"))
        assert video2["hash"] != video["hash"] and skeleton2["hash"] != skeleton["hash"]
        # keyboard: right arrow steps one frame; a gap frame says "no pose"
        driver.find_element("tag name", "body").send_keys("\ue014")  # ARROW_RIGHT
        assert driver.find_element("id", "frame-label").text.startswith(f"frame {target + 1} ")
        driver.execute_script("const s = document.getElementById('slider'); s.value = arguments[0];"
                              "s.dispatchEvent(new Event('input', {bubbles: true}));", GAP.start + 1)
        blank = driver.execute_script(_PIXELS, "skeleton")
        assert blank["hash"] != skeleton2["hash"]
        # play runs the timeline at the video's rate, pause stops it
        # (from the first frame at 0.25x, so that a slow, shared machine cannot reach the end of the
        # timeline, where play stops by itself, before the second click)
        driver.execute_script("const s = document.getElementById('speed'); s.value = '0.25';"
                              "s.dispatchEvent(new Event('change', {bubbles: true}));"
                              "const t = document.getElementById('slider'); t.value = 0;"
                              "t.dispatchEvent(new Event('input', {bubbles: true}));")
        shown = driver.execute_script("return document.body.dataset.frame")
        driver.find_element("id", "play").click()
        _wait(driver, "return document.body.dataset.frame !== arguments[0]", shown)
        assert driver.find_element("id", "play").text == "pause"
        driver.find_element("id", "play").click()
        assert driver.find_element("id", "play").text == "play"
        stopped = driver.execute_script("return document.body.dataset.frame")
        time.sleep(0.5)
        assert driver.execute_script("return document.body.dataset.frame") == stopped
        # dragging rotates the skeleton
        from selenium.webdriver import ActionChains

        _load(driver, viewed["out"] / "view.html")
        before = driver.execute_script(_PIXELS, "skeleton")["hash"]
        canvas = driver.find_element("id", "skeleton")
        ActionChains(driver).move_to_element(canvas).click_and_hold().move_by_offset(60, 0).release().perform()
        assert driver.execute_script(_PIXELS, "skeleton")["hash"] != before
        charts = driver.execute_script("return document.querySelectorAll('#charts canvas').length")
        assert charts >= 4
        driver.save_screenshot(str(tmp_path / "viewer.png"))
        severe = [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
        assert not severe, severe
    finally:
        driver.quit()
    assert (tmp_path / "viewer.png").stat().st_size > 10_000


def save_screenshot(page: Path, png: Path, *, width: int = 1280, height: int = 1640) -> None:
    """Screenshot of a viewer page (at its first tracked frame, then half-way through its track)."""
    with tempfile.TemporaryDirectory() as tmp:
        driver = _browser(Path(tmp), width=width, height=height)
        try:
            _load(driver, page)
            driver.execute_script("const s = document.getElementById('slider');"
                                  "s.value = Math.round(s.max * 0.4); s.dispatchEvent(new Event('input'));")
            time.sleep(0.5)
            driver.save_screenshot(str(png))
        finally:
            driver.quit()


if __name__ == "__main__":  # python tests/registry/test_view.py PAGE PNG
    save_screenshot(Path(sys.argv[1]), Path(sys.argv[2]))
