"""`scenemotion browse`: OUT/index.html over a real populate output, opened in headless Chromium (Playwright).

The output: 2 samples of sit,stand on the shipped bedroom (optimisation off, the default motion.glb) and a
sequence that failed (`fly` is no action), both recorded by `populate` itself. The browser tests are skipped
only where Debian's chromium or the `playwright` package is missing (no browser download:
`executable_path=/usr/bin/chromium`).
"""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator
from urllib.parse import quote
from urllib.request import urlopen

import numpy as np
import pytest
import trimesh
from PIL import Image
from typer.testing import CliRunner

from scenemotion.browse import browse_data, make_server, write_browser
from scenemotion.browse.page import ASSET_DIR, VIEWER_JS
from scenemotion.cli import app
from scenemotion.config import DEFAULT_POPULATE, DEFAULT_PREPROCESS
from scenemotion.errors import UnknownActionError
from scenemotion.pipeline import load_pipeline_models, populate
from scenemotion.pipeline.report import merge_reports
from scenemotion.render.glb import write_animated_glb

ROOM = Path(__file__).resolve().parents[1] / "data" / "scenes" / "bedroom_0.ply"
CHROMIUM = Path("/usr/bin/chromium")
#: software WebGL: headless Chromium has no GPU here
CHROMIUM_FLAGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
#: the player's background (#2a2e33), what an empty canvas shows
BACKGROUND = np.array([0x2A, 0x2E, 0x33])


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    """A real output folder: sit,stand × 2 samples (ok) and sit,fly (failed), then its page."""
    out = tmp_path_factory.mktemp("browse_out")
    cache = tmp_path_factory.mktemp("browse_cache")
    # a 10 cm voxel preprocesses the room in 2 s instead of 12; vertices: for a morph-target GLB below
    config = DEFAULT_POPULATE.replace(optimize=False, export_vertices=True,
                                      preprocess=DEFAULT_PREPROCESS.replace(voxel_m=0.1))
    models = load_pipeline_models(config)
    populate(ROOM, ["sit", "stand"], 2, 0, config, out=out, cache_root=str(cache), models=models)
    with pytest.raises(UnknownActionError):
        populate(ROOM, ["sit", "fly"], 1, 0, config, out=out, cache_root=str(cache), models=models)
    write_browser(out)
    return out


def _ok_samples(out: Path) -> list[dict[str, Any]]:
    """The samples of `out`'s merged report."""
    report = json.loads((out / "report.json").read_text())
    return [s for sc in report["scenes"].values() for s in sc["samples"]]


# ---- without a browser ----------------------------------------------------------------------------------


def test_browse_without_a_report_names_the_folder(tmp_path: Path) -> None:
    """`scenemotion browse` on a folder with no report.json: exit 2, one line naming the folder."""
    result = CliRunner().invoke(app, ["browse", str(tmp_path)])
    assert result.exit_code == 2
    assert str(tmp_path) in result.output and "no report.json" in result.output
    assert not (tmp_path / "index.html").exists()


def test_failed_samples_of_a_partial_sequence_become_rows(out: Path, tmp_path: Path) -> None:
    """A "partial" sequence's failed samples (only in its own report) are rows with their stage and error."""
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    seq = copy / "bedroom_0" / "sit-stand_seed0" / "report.json"
    rep = json.loads(seq.read_text())
    rep.update(status="partial", samples_requested=3,
               failed_samples=[{"sample": 2, "seed": 5, "stage": "anchors", "error": "no reachable seat </script>"}])
    seq.write_text(json.dumps(rep))
    merge_reports(copy)
    data = browse_data(copy)
    fields = {name: i for i, name in enumerate(data["fields"])}
    failed = [r for r in data["rows"] if r[fields["status"]] == "failed"]
    assert sorted((r[fields["sample"]], r[fields["error"]]) for r in failed if r[fields["sample"]] is not None) == \
        [(2, "anchors: no reachable seat </script>")]
    assert data["summary"]["samples"] == 2 and data["summary"]["failed"] == 2  # + the failed sit,fly sequence
    page = write_browser(copy).read_text()
    assert "</script>\"" not in page and "no reachable seat \\u003c/script>" in page  # cannot close the script


def test_page_bytes_are_the_same_for_the_same_outputs_anywhere(out: Path, tmp_path: Path) -> None:
    """Rewriting gives the same bytes, so does a copy of the folder elsewhere; links are relative."""
    page = out / "index.html"
    before = page.read_bytes()
    write_browser(out)
    assert page.read_bytes() == before
    copy = tmp_path / "elsewhere"
    shutil.copytree(out, copy)
    (copy / "index.html").unlink()
    assert write_browser(copy).read_bytes() == before
    text = before.decode()
    assert str(out) not in text and str(out.parent) not in text
    assert sorted(set(re.findall(r'(?:src|href)="([^"]*)"', text))) == ["data:,", f"{ASSET_DIR}/{VIEWER_JS}"]
    data = browse_data(out)
    urls = [r[data["fields"].index(k)] for r in data["rows"] for k in ("preview", "glb")]
    assert sum(u is not None for u in urls) == 4 and all(":" not in u and not u.startswith("/") for u in urls if u)
    assert (out / ASSET_DIR / VIEWER_JS).read_bytes().startswith(b"(()=>{")
    assert not [p for p in out.rglob(".*tmp-*")]  # atomic writes leave no temp file


def test_browse_command_serves_the_page_and_the_glbs(out: Path) -> None:
    """`scenemotion browse OUT --serve --port 0` writes the page, prints its URL and serves the sample files."""
    proc = subprocess.Popen([sys.executable, "-m", "scenemotion.cli", "browse", str(out), "--serve", "--port", "0"],
                            stdout=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline(), proc.stdout.readline()]
        assert lines[0].split() == ["page", str(out / "index.html")]
        url = re.search(r"http://127\.0\.0\.1:\d+/index\.html", lines[1]).group(0)
        with urlopen(url, timeout=10) as r:
            assert r.read() == (out / "index.html").read_bytes()
        glb = f"{_ok_samples(out)[0]['folder']}/motion.glb"
        with urlopen(url.replace("index.html", glb), timeout=10) as r:
            assert r.headers["Content-Type"] == "model/gltf-binary" and r.read(4) == b"glTF"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


# ---- in Chromium -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Headless Debian chromium driven by Playwright."""
    sync_api = pytest.importorskip("playwright.sync_api")
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium is not installed (apt-get install chromium)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
        yield b
        b.close()


def _open(browser: Any, url: str) -> tuple[Any, list[str]]:
    """A page at `url` and the list its console errors and uncaught exceptions are appended to."""
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"{m.type}: {m.text}") if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    page.goto(url)
    page.wait_for_function("window.smBrowser !== undefined")  # list rendered, player made
    return page, errors


def _rows(page: Any) -> list[dict[str, str]]:
    """Each table row's status, sample and (for ok rows) non_collision cell text."""
    return page.eval_on_selector_all("#rows tbody tr", """trs => trs.map(tr => ({
        status: tr.dataset.status, sample: tr.cells[3].textContent, text: tr.textContent,
        nc: tr.cells[6] ? tr.cells[6].textContent : null}))""")


def test_page_from_file_lists_samples_sorts_and_filters(out: Path, browser: Any) -> None:
    """Opened from file:// with no console error: every sample and the failed sequence with its error, the
    metric header sorts, the action and threshold filters change the rows; the player says to use --serve."""
    page, errors = _open(browser, (out / "index.html").as_uri())
    rows = _rows(page)
    samples = _ok_samples(out)
    assert len(samples) == 2
    assert sorted(r["status"] for r in rows) == ["failed", "ok", "ok"]
    failed = next(r for r in rows if r["status"] == "failed")
    assert "sit-fly_seed0" in failed["text"] and "unknown action 'fly'" in failed["text"]
    assert "2 samples" in page.text_content("#summary")
    assert "--serve" in page.text_content("#player-note")

    nc = {str(s["sample"]): s["metrics"]["non_collision"] for s in samples}
    assert len(set(nc.values())) == 2
    page.click('th[data-sort="m:non_collision"]')
    order = [r["sample"] for r in _rows(page)]
    assert order == sorted(nc, key=nc.get) + ["–"]  # ascending; the failed row (no metrics) last
    assert page.get_attribute('th[data-sort="m:non_collision"]', "aria-sort") == "ascending"
    page.click('th[data-sort="m:non_collision"]')
    assert [r["sample"] for r in _rows(page)] == sorted(nc, key=nc.get, reverse=True) + ["–"]

    page.select_option("#f-action", "stand")
    assert len(_rows(page)) == 2
    page.select_option("#f-action", "fly")
    assert [r["status"] for r in _rows(page)] == ["failed"]
    page.select_option("#f-action", "")
    page.select_option("#f-metric", "non_collision")
    middle = sum(nc.values()) / 2
    page.fill("#f-value", f"{middle:.6f}")
    assert [r["sample"] for r in _rows(page)] == [max(nc, key=nc.get)]
    page.select_option("#f-op", "le")
    assert [r["sample"] for r in _rows(page)] == [min(nc, key=nc.get)]
    page.fill("#f-value", "")
    assert len(_rows(page)) == 3

    page.set_input_files("#open-glb", str(out / samples[0]["folder"] / "motion.glb"))  # file:// fallback
    page.wait_for_function("document.getElementById('player').dataset.state === 'playing'", timeout=20000)
    assert errors == []
    page.close()


@contextmanager
def _served(folder: Path) -> Iterator[str]:
    """`folder` served by `make_server` on a free port: its base URL."""
    server = make_server(folder, port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_port}"
    finally:
        server.shutdown()
        server.server_close()


def _canvas(page: Any, path: Path) -> tuple[float, int]:
    """A screenshot of the player's canvas: (share of non-background pixels, count of orange body pixels)."""
    page.locator("#canvas").screenshot(path=str(path))
    pixels = np.asarray(Image.open(path).convert("RGB")).astype(int)
    differs = np.abs(pixels - BACKGROUND).sum(axis=2) > 30
    body = (pixels[..., 0] > pixels[..., 1] + 40) & (pixels[..., 1] > pixels[..., 2] + 15)
    return float(differs.mean()), int(body.sum())


def _wait_playing(page: Any) -> None:
    """Until the player has loaded its GLB and is past frame 5."""
    page.wait_for_function("document.getElementById('player').dataset.state === 'playing'", timeout=20000)
    page.wait_for_function("Number(document.getElementById('player').dataset.frame) > 5", timeout=20000)


def test_player_renders_the_sample_in_its_room(out: Path, browser: Any, tmp_path: Path) -> None:
    """Served over HTTP: the canvas shows the room and the body (not the empty background), plays at 30 fps
    and pauses; no console error."""
    with _served(out) as base:
        page, errors = _open(browser, f"{base}/index.html")
        _wait_playing(page)
        assert "30 fps" in page.text_content("#frame")
        named = _room_reference(out / _ok_samples(out)[0]["folder"] / "motion.glb")
        parts = "2" if named and named.endswith(".glb") else "1"  # body-only motion.glb + the room.glb it names
        assert page.get_attribute("#player", "data-parts") == parts
        filled, body = _canvas(page, tmp_path / "canvas.png")
        assert filled > 0.3, f"canvas mostly background ({filled:.2f} of pixels differ)"
        assert body > 150, f"body not visible ({body} orange pixels)"

        page.click("#play")  # pause: the frame holds
        held = page.get_attribute("#player", "data-frame")
        page.wait_for_timeout(400)
        assert page.get_attribute("#player", "data-state") == "paused"
        assert page.get_attribute("#player", "data-frame") == held
        assert errors == []
        page.close()


def _room_reference(glb: Path) -> str | None:
    """`asset.extras.room` of a motion.glb (the room file it names, or "embedded"), None when absent."""
    raw = glb.read_bytes()
    doc = json.loads(raw[20:20 + struct.unpack_from("<I", raw, 12)[0]])
    return doc["asset"].get("extras", {}).get("room")


def test_player_shows_a_self_contained_motion_glb_without_loading_room_glb(out: Path, browser: Any,
                                                                         tmp_path: Path) -> None:
    """A motion.glb holding its room (the one-morph-target-per-frame writer, room embedded) plays alone although
    the scene's room.glb may exist: one glTF file shown, room and body on the canvas."""
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    sample = _ok_samples(out)[0]["folder"]
    motion = np.load(copy / sample / "motion.npz")
    room = trimesh.load(ROOM, process=False)
    write_animated_glb(copy / sample / "motion.glb", room, motion["faces"], motion["vertices"], float(motion["fps"]))
    assert _room_reference(copy / sample / "motion.glb") is None
    write_browser(copy)
    with _served(copy) as base:
        page, errors = _open(browser, f"{base}/index.html#sample={quote(sample)}")
        _wait_playing(page)
        assert page.text_content("#d-title").endswith("sample 0")
        assert page.get_attribute("#player", "data-parts") == "1"
        filled, body = _canvas(page, tmp_path / "canvas.png")
        assert filled > 0.3 and body > 150, (filled, body)
        assert errors == []
        page.close()
