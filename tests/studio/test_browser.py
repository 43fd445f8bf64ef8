"""The studio in a real browser: Debian's chromium, driven by Playwright, against the app on a loopback port.

Most tests run the random `tiny` pipeline at 64² with 2 steps; one runs the shipped trained pipeline on the
bundled `swirl` sketch with the page's defaults. `make test` installs chromium as root (`apt-get install
chromium`); `SMOKE_VIDEO_CHROMIUM` points elsewhere. Screenshots go to `$SMOKE_VIDEO_TEST_ARTIFACTS` (default
outputs/test-artifacts/): `studio-tiny.png` and `studio.png` (the trained pipeline), which the test also writes
to `$SMOKE_VIDEO_WRITE_SCREENSHOT` when set — the README's picture:

    SMOKE_VIDEO_WRITE_SCREENSHOT=docs/studio.png .venv/bin/python -m pytest tests/studio/test_browser.py -k trained
"""

import os
import re
import socket
import urllib.parse
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import cv2
import imageio.v3 as iio
import numpy as np
import PIL.Image
import pytest

from smoke_video.examples import EXAMPLES, sketch_path
from smoke_video.pipelines.sketch_input import load_mask, load_sketch


CHROMIUM = os.environ.get("SMOKE_VIDEO_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ARTIFACTS = Path(os.environ.get("SMOKE_VIDEO_TEST_ARTIFACTS", "outputs/test-artifacts"))
WRITE_SCREENSHOT = os.environ.get("SMOKE_VIDEO_WRITE_SCREENSHOT")  # e.g. docs/studio.png
WAIT_MS = 120_000  # generous: a loaded 2-core machine; a tiny generation takes a few seconds
DONE = re.compile(r"Done: (\d+) frames in (\S+)\.")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    from diffusers.utils import logging as diffusers_logging

    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
    from smoke_video.studio.app import build_app, launch
    from smoke_video.studio.stages import GenerationSettings

    diffusers_logging.set_verbosity_error()
    pipe = SmokeVideoPipeline.from_preset("tiny")
    pipe.set_progress_bar_config(disable=True)
    pipe.unet.register_to_config(sampling_num_inference_steps=2)  # the video's own steps, as a trained model records
    out = tmp_path_factory.mktemp("studio-runs")
    defaults = GenerationSettings(prompt="white smoke", num_frames=4, steps=2)
    demo = build_app(
        pipe, pipeline_name="tiny", trained=False, out_root=out, warning="random weights", defaults=defaults
    )
    url = launch(demo, "127.0.0.1", free_port(), out)
    yield SimpleNamespace(url=url, out=out, pipe=pipe)
    demo.close()


@pytest.fixture(scope="module")
def trained_studio(tmp_path_factory):
    """The studio on the shipped trained pipeline with the page's own defaults, as `smoke-video studio` starts."""
    from smoke_video.pipelines.pretrained import load_pipeline
    from smoke_video.studio.app import build_app, launch

    pipe = load_pipeline()
    assert pipe.provenance is not None and not pipe.provenance.is_random
    pipe.set_progress_bar_config(disable=True)
    out = tmp_path_factory.mktemp("studio-trained-runs")
    demo = build_app(pipe, pipeline_name="smoke-cpu", trained=True, out_root=out)
    url = launch(demo, "127.0.0.1", free_port(), out)
    yield SimpleNamespace(url=url, out=out, pipe=pipe)
    demo.close()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not os.access(CHROMIUM, os.X_OK):
        pytest.fail(f"browser tests: expected chromium at {CHROMIUM} (apt-get install -y chromium), got none")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


def _pages(browser, url: str):
    """Yields `open_()` -> a fresh tab (its own Gradio session) on `url`; afterwards closes the tabs and checks that
    no request left loopback (Gradio must not phone home, nor fetch fonts or scripts from anywhere)."""
    contexts, outside = [], []

    def open_():
        context = browser.new_context(viewport={"width": 1400, "height": 1100})
        contexts.append(context)
        page = context.new_page()
        page.set_default_timeout(WAIT_MS)
        page.on("request", lambda r: outside.append(r.url) if _leaves_loopback(r.url) else None)
        page.goto(url)
        page.wait_for_selector("#canvas canvas")
        return page

    yield open_
    for context in contexts:
        context.close()
    assert outside == []


@pytest.fixture
def open_page(browser, studio):
    """`open_page()` -> a fresh tab on the tiny studio; no request may leave loopback."""
    yield from _pages(browser, studio.url)


@pytest.fixture
def open_trained_page(browser, trained_studio):
    """`open_trained_page()` -> a fresh tab on the trained studio; no request may leave loopback."""
    yield from _pages(browser, trained_studio.url)


def _leaves_loopback(url: str) -> bool:
    parsed = urllib.parse.urlparse(url)
    return parsed.scheme in ("http", "https", "ws", "wss") and parsed.hostname not in ("127.0.0.1", "localhost")


def draw(page, strokes: list[list[tuple[float, float]]]) -> None:
    """Mouse strokes on the canvas; points (x, y) are fractions of the canvas (0..1, y down)."""
    from smoke_video.studio.app import CANVAS_LONG_SIDE  # the tiny pipeline is square: the canvas is too

    page.get_by_role("button", name="Brush").first.click()
    box = page.locator("#canvas canvas").first.bounding_box()  # the editor's stage; the canvas sits centred in it
    zoom = float(re.search(r"(\d+)%", page.locator("#canvas").inner_text()).group(1)) / 100.0
    side = CANVAS_LONG_SIDE * zoom  # the canvas's size on screen
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    for points in strokes:
        page.mouse.move(cx + (points[0][0] - 0.5) * side, cy + (points[0][1] - 0.5) * side)
        page.mouse.down()
        for x, y in points[1:]:
            page.mouse.move(cx + (x - 0.5) * side, cy + (y - 0.5) * side, steps=6)
        page.mouse.up()


def select_layer(page, name: str) -> None:
    page.get_by_role("button", name="Show Layers").click()
    page.locator("#canvas").get_by_text(name, exact=True).click()


def set_number(page, elem_id: str, value: int) -> None:
    field = page.locator(f"#{elem_id} input[type=number]")
    field.fill(str(value))
    field.press("Enter")


def wait_done(page) -> tuple[int, Path]:
    """Wait for the generation to finish; (frames, run folder) from the status line."""
    page.wait_for_function("() => /Done: |error/.test(document.querySelector('#status').innerHTML)")
    match = DONE.search(page.locator("#status").inner_text())
    assert match, page.locator("#status").inner_text()
    return int(match.group(1)), Path(match.group(2))


def download_names(page) -> set[str]:
    """The file names the Downloads box lists (it shows stem and suffix on separate lines)."""
    return set(re.findall(r"[\w-]+\.\w+", page.locator("#downloads").inner_text().replace("\n.", ".")))


def video_frames(page, elem_id: str, tmp_path: Path) -> np.ndarray:
    """The mp4 the page's video element plays (fetched from its src), decoded; the browser must decode it too."""
    video = page.locator(f"#{elem_id} video")
    video.wait_for()
    page.wait_for_function(f"() => document.querySelector('#{elem_id} video').readyState >= 2")
    assert video.evaluate("v => v.videoWidth") > 0  # chromium plays it
    path = tmp_path / f"{elem_id}.mp4"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(urllib.request.urlopen(video.get_attribute("src"), timeout=30).read())
    return iio.imread(path)  # (F, H, W, 3)


APPEARANCE_TIMES = """() => {
    window.seen = {};
    const selectors = {psi: "#psi img", first_frame: "#first-frame img", video: "#video video"};
    const note = () => {
        for (const [name, selector] of Object.entries(selectors))
            if (!(name in window.seen) && document.querySelector(selector)) window.seen[name] = performance.now();
    };
    new MutationObserver(note).observe(document.body, {subtree: true, childList: true, attributes: true});
}"""
WAVES = [[(0.1, y + 0.05), (0.25, y - 0.08), (0.4, y + 0.05), (0.6, y - 0.08)] for y in (0.2, 0.4, 0.6, 0.8)]
RIGHT_EDGE = [[(0.9, 0.1), (0.9, 0.9)]]  # a stroke on the right only, to undo


def test_draw_generate_stage_by_stage_then_simulate(open_page, tmp_path):
    page = open_page()
    draw(page, WAVES + RIGHT_EDGE)
    page.get_by_role("button", name="Undo").click()  # the right-hand stroke goes
    page.fill("#prompt textarea", "thick white smoke, black background")
    set_number(page, "frames", 5)
    page.evaluate(APPEARANCE_TIMES)
    page.click("#generate")
    frames, run = wait_done(page)
    assert frames == 5
    seen = page.evaluate("window.seen")  # ψ, then the first frame, then the video: each as soon as it exists
    assert seen["psi"] <= seen["first_frame"] <= seen["video"] and seen["psi"] < seen["video"], seen
    video = video_frames(page, "video", tmp_path)
    assert video.shape == (5, 64, 64, 3)  # the number of frames asked for, at the pipeline's size
    downloads = download_names(page)
    for name in ("video.mp4", "video.gif", "psi.npy", "psi.png", "first_frame.png", "sketch.png", "settings.json"):
        assert name in downloads and (run / name).is_file()
    assert np.array_equal(iio.imread(run / "video.mp4"), video)  # this run's video, not another
    sketch = np.asarray(PIL.Image.open(run / "sketch.png"))  # (H, W, 4), as drawn
    inked = (sketch[..., 3] > 0) & (sketch[..., :3].mean(-1) < 128)
    width = inked.shape[1]
    assert inked[:, : int(0.6 * width)].sum() > 500 and inked[:, int(0.75 * width) :].sum() == 0  # undone: gone

    set_number(page, "sim-size", 32)
    set_number(page, "sim-frames", 8)
    page.click("#simulate")
    simulated = video_frames(page, "simulated", tmp_path)
    assert simulated.shape == (8, 32, 32, 3)
    assert (run / "simulated" / "fields.npz").is_file() and "smoke.mp4" in download_names(page)
    page.locator("#video video").evaluate("v => { v.pause(); v.currentTime = v.duration / 2; }")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "studio-tiny.png"), full_page=True)


def test_trained_default_on_the_swirl_sketch_makes_smoke_and_the_screenshot(open_trained_page, tmp_path):
    """The shipped model, the bundled sketch and prompt, the page's defaults: real smoke, and the README's picture."""
    page = open_trained_page()
    page.set_default_timeout(10 * WAIT_MS)  # 150 steps of the real model: seconds, over 10 min on a loaded CPU
    assert page.locator("#pipeline-warning").count() == 0  # trained weights: no warning banner
    page.set_input_files("#upload input[type=file]", str(sketch_path("swirl")))
    wait_status(page, "Sketch loaded")
    page.wait_for_timeout(2000)  # the editor draws the new background after the value arrives
    page.fill("#prompt textarea", EXAMPLES["swirl"]["prompt"])
    page.click("#generate")
    frames, run = wait_done(page)
    assert frames == 16  # the page's default
    video = video_frames(page, "video", tmp_path).astype(np.float64) / 255.0  # (F, H, W, 3)
    first = np.asarray(PIL.Image.open(run / "first_frame.png").convert("RGB"), np.float64) / 255.0
    # white smoke on black, as the prompt says: a dark background with bright smoke, not noise or a flat image
    assert np.median(first) < 0.2 and np.quantile(first, 0.99) > 0.5
    # smoke moves a little from frame to frame (random weights flicker: frame changes of a tenth of the range)
    assert np.abs(np.diff(video, axis=0)).mean() < 0.05 and video.std() > 0.05
    psi = np.load(run / "psi.npy")
    assert np.abs(psi).max() > 0 and np.isfinite(psi).all()

    set_number(page, "sim-frames", 48)
    page.click("#simulate")
    assert video_frames(page, "simulated", tmp_path).shape[0] == 48
    page.locator("#video video").evaluate("v => { v.pause(); v.currentTime = v.duration / 2; }")
    page.locator("#simulated video").evaluate("v => { v.pause(); v.currentTime = v.duration / 2; }")
    page.wait_for_timeout(500)  # the paused frames are drawn
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "studio.png"), full_page=True)
    if WRITE_SCREENSHOT:
        page.screenshot(path=WRITE_SCREENSHOT, full_page=True)


def wait_status(page, text: str) -> str:
    """Wait until the status line contains `text` (each step below expects a message unlike the last one)."""
    page.wait_for_function("text => document.querySelector('#status').innerText.includes(text)", arg=text)
    status = page.locator("#status").inner_text()
    assert "Traceback" not in status
    return status


def test_bad_input_shows_a_message_and_the_app_keeps_serving(open_page, tmp_path):
    (tmp_path / "notes.txt").write_text("not an image\n")
    (tmp_path / "fake.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 100)
    PIL.Image.new("L", (6000, 6000), 255).save(tmp_path / "huge.png")  # 36 MP in 50 kB of PNG
    good = np.full((300, 500), 255, np.uint8)  # black on white, another aspect than the canvas
    cv2.polylines(good, [np.array([[20, 250], [200, 60], [350, 200], [480, 40]], np.int32)], False, 0, 3)
    cv2.imwrite(str(tmp_path / "sketch.png"), good)

    def upload(name: str) -> None:
        page.set_input_files("#upload input[type=file]", str(tmp_path / name))

    page = open_page()
    page.click("#generate")
    wait_status(page, "The canvas is empty")
    draw(page, WAVES[:1])
    page.get_by_role("button", name="Clear canvas").click()
    upload("notes.txt")
    wait_status(page, "expected an image file (PNG, JPEG, WebP, BMP, ...), got 'notes.txt'")
    page.click("#generate")
    wait_status(page, "The canvas is empty")  # cleared is empty
    upload("fake.png")
    wait_status(page, "got 'fake.png', which is not a readable image")
    upload("huge.png")
    wait_status(page, "expected an image of at most 16.8 megapixels, got 'huge.png' of 6000x6000 pixels")
    upload("sketch.png")
    wait_status(page, "Sketch loaded")
    page.wait_for_timeout(2000)  # the editor draws the new background after the value arrives

    select_layer(page, "erase mask")  # paint over the right part of the uploaded sketch
    draw(page, [[(0.5 + 0.05 * k, 0.1 if k % 2 else 0.9) for k in range(9)]])
    page.click("#generate")
    frames, run = wait_done(page)
    assert frames == 4 and video_frames(page, "video", tmp_path).shape[0] == 4  # it still serves
    assert (run / "erase_mask.png").is_file() and "erase_mask.png" in download_names(page)
    strokes = load_sketch(str(run / "sketch.png"), 64, 64)  # (1, 1, 64, 64): the upload, as the pipeline sees it
    erase = load_mask(str(run / "erase_mask.png"), 64, 64)
    masked = cv2.imread(str(run / "masked_sketch.png"), cv2.IMREAD_GRAYSCALE) / 255.0
    assert float((strokes * erase).sum()) > 3  # the mask covers some strokes ...
    np.testing.assert_allclose(masked, (strokes * (1 - erase))[0, 0].numpy(), atol=1 / 255)  # ... and erased them
    assert erase[..., :24].max() == 0  # only where it was painted


def test_two_tabs_generating_at_once_both_get_their_own_results(open_page, tmp_path):
    pages = [open_page(), open_page()]
    for i, page in enumerate(pages):
        draw(page, WAVES[i::2])
        set_number(page, "seed", 10 + i)
        set_number(page, "frames", 3 + i)
    for page in pages:
        page.click("#generate")  # the second click lands while the first runs
    results = [wait_done(page) for page in pages]
    assert [frames for frames, _ in results] == [3, 4]
    assert results[0][1] != results[1][1]  # each its own run folder
    videos = [video_frames(page, "video", tmp_path / f"tab{i}") for i, page in enumerate(pages)]
    assert [v.shape[0] for v in videos] == [3, 4]
    for (_, run), video in zip(results, videos):
        assert np.array_equal(iio.imread(run / "video.mp4"), video)


def _api(url: str, name: str, data: list) -> tuple[str, str]:
    """Call the studio's event `name` over its HTTP API as any client could: (last SSE event, its data)."""
    import json

    body = json.dumps({"data": data}).encode()
    request = urllib.request.Request(
        f"{url.rstrip('/')}/gradio_api/call/{name}", data=body, headers={"Content-Type": "application/json"}
    )
    event_id = json.loads(urllib.request.urlopen(request, timeout=30).read())["event_id"]
    stream = urllib.request.urlopen(f"{url.rstrip('/')}/gradio_api/call/{name}/{event_id}", timeout=WAIT_MS / 1000)
    event, payload = "", ""
    for raw in stream.read().decode().splitlines():
        if raw.startswith("event:"):
            event = raw.split(":", 1)[1].strip()
        elif raw.startswith("data:"):
            payload = raw.split(":", 1)[1].strip()
    return event, payload


def _upload(url: str, name: str, content: bytes) -> dict:
    """A file uploaded the way the page uploads one; its FileData."""
    import json

    boundary = "smokevideoboundary"
    body = (
        (
            f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="{name}"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n"
        ).encode()
        + content
        + f"\r\n--{boundary}--\r\n".encode()
    )
    request = urllib.request.Request(
        f"{url.rstrip('/')}/gradio_api/upload",
        data=body,
        headers={"Content-Type": f"multipart/form-data; boundary={boundary}"},
    )
    path = json.loads(urllib.request.urlopen(request, timeout=30).read())[0]
    return {"path": path, "meta": {"_type": "gradio.FileData"}, "orig_name": name}


def _file(path: str) -> dict:
    return {"path": path, "meta": {"_type": "gradio.FileData"}, "orig_name": Path(path).name}


GOOD = ["white smoke", "", 0, 2, 1, 1.0, 1.0, "none", 0.3, 1.0]  # prompt ... motion, style, its strength, scale
API_CASES = {
    "generate-malformed-editor": ("generate", lambda s: ["not an editor", *GOOD]),
    "generate-too-few-values": ("generate", lambda s: [None]),
    "generate-text-file-in-editor": (
        "generate",
        lambda s: [{"background": _upload(s.url, "notes.png", b"just text"), "layers": [], "composite": None}, *GOOD],
    ),
    "generate-frames-a-string": (
        "generate",
        lambda s: [None, "white smoke", "", 0, "many", 1, 1.0, 1.0, "none", 0.3, 1.0],
    ),
    "upload-never-uploaded-path": ("on_upload", lambda s: [_file("/etc/hostname")]),
    "upload-text-file": ("on_upload", lambda s: [_upload(s.url, "notes.txt", b"just text")]),
    "simulate-malformed-run": ("simulate", lambda s: [{"a": 1}, 7, 32, 8, 1.0]),
    "simulate-never-uploaded-run": ("simulate", lambda s: ["/etc", [], 32, 8, 1.0]),
}


@pytest.mark.parametrize("name, data", list(API_CASES.values()), ids=list(API_CASES))
def test_every_bad_api_request_gets_a_message(studio, name, data, capfd):
    """A request the page would not send gets a message (a gr.Error or the page's status line), never
    `{"error": null}`, and no traceback on the studio's terminal (a payload that fails Gradio's own preprocessing
    included); and the studio keeps serving."""
    capfd.readouterr()
    event, payload = _api(studio.url, name, data(studio))
    assert "Traceback" not in capfd.readouterr().err, name
    if event == "error":
        assert payload not in ("", "null", "None"), f"{name}: an error without a message"
    else:
        assert event == "complete" and "error" in payload, (event, payload)
    assert urllib.request.urlopen(studio.url, timeout=30).status == 200
