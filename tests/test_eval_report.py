"""report.html in headless Chromium: loads without console errors, draws the models, shows report.json.

The browser is driven through the DevTools protocol over --remote-debugging-pipe (file descriptors 3
and 4, NUL-separated JSON), which needs no websocket library.
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from PIL import Image

from secad.errors import InputError
from secad.eval.report import write_bench_report, write_report

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--window-size=1280,1100",
    "--remote-debugging-pipe",
]


def _chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if not found:
        pytest.skip("chromium is not installed (.ci/run installs it from Debian: apt-get install chromium)")
    return found


class DevTools:
    """A minimal DevTools-protocol client for one page over Chromium's debugging pipe."""

    def __init__(self, executable: str) -> None:
        self.profile = tempfile.mkdtemp(prefix="secad-chromium-")
        to_browser_read, to_browser_write = os.pipe()
        from_browser_read, from_browser_write = os.pipe()
        # Above 10 so that placing them on 3 and 4 in the child cannot clobber one another.
        child_in = fcntl.fcntl(to_browser_read, fcntl.F_DUPFD, 10)
        child_out = fcntl.fcntl(from_browser_write, fcntl.F_DUPFD, 10)

        def place_pipes() -> None:
            os.dup2(child_in, 3)
            os.dup2(child_out, 4)

        self.process = subprocess.Popen(
            [executable, *CHROMIUM_FLAGS, f"--user-data-dir={self.profile}", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(3, 4),
            preexec_fn=place_pipes,
        )
        for fd in (to_browser_read, from_browser_write, child_in, child_out):
            os.close(fd)
        self.writer = os.fdopen(to_browser_write, "wb", buffering=0)
        self.reader = os.fdopen(from_browser_read, "rb", buffering=0)
        self.messages: queue.Queue[dict[str, Any]] = queue.Queue()
        self.events: list[dict[str, Any]] = []
        self.next_id = 0
        threading.Thread(target=self._read, daemon=True).start()
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        self.session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable", session=True)

    def _read(self) -> None:
        buffer = b""
        while True:
            chunk = self.reader.read(1 << 16)
            if not chunk:
                return
            buffer += chunk
            while b"\0" in buffer:
                message, buffer = buffer.split(b"\0", 1)
                self.messages.put(json.loads(message))

    def call(self, method: str, session: bool = False, timeout: float = 60.0, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        request: dict[str, Any] = {"id": self.next_id, "method": method, "params": params}
        if session:
            request["sessionId"] = self.session
        self.writer.write(json.dumps(request).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            message = self.messages.get(timeout=max(0.1, deadline - time.monotonic()))
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})
            self.events.append(message)

    def evaluate(self, expression: str) -> Any:
        result = self.call(
            "Runtime.evaluate", session=True, expression=expression, returnByValue=True, awaitPromise=True
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def drain(self) -> None:
        while not self.messages.empty():
            self.events.append(self.messages.get())

    def errors(self) -> list[str]:
        self.drain()
        found = []
        for event in self.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.exceptionThrown":
                found.append(json.dumps(params["exceptionDetails"])[:500])
            elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                found.append(json.dumps(params.get("args"))[:500])
            elif method == "Log.entryAdded" and params["entry"].get("level") == "error":
                found.append(params["entry"].get("text", "")[:500])
        return found

    def requested(self) -> list[str]:
        """Every URL the page has asked for (documents, scripts, modules, images, fetches)."""
        self.drain()
        return [
            event["params"]["request"]["url"]
            for event in self.events
            if event.get("method") == "Network.requestWillBeSent"
        ]

    def fetched_from_elsewhere(self) -> list[str]:
        """The URLs asked for that are not the page's own files or inline data."""
        return [url for url in self.requested() if url.split(":", 1)[0] not in ("file", "data", "blob")]

    def screenshot(self) -> Image.Image:
        data = self.call("Page.captureScreenshot", session=True, format="png")["data"]
        return Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB")

    def close(self) -> None:
        try:
            self.writer.close()
            self.process.terminate()
            self.process.wait(timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            self.process.kill()
            self.process.wait(timeout=20)
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def browser() -> Any:
    client = DevTools(_chromium())
    yield client
    client.close()


def _open(browser: DevTools, page: Path, ready_when: str, timeout: float = 60.0) -> None:
    url = page.resolve().as_uri()
    browser.call("Page.navigate", session=True, url=url)
    loaded = f"location.href === {json.dumps(url)} && document.readyState === 'complete' && ({ready_when})"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if browser.evaluate(loaded):
                return
        except RuntimeError:  # the execution context is replaced while the page loads
            pass
        time.sleep(0.2)
    raise AssertionError(f"page did not become ready: {browser.evaluate('document.body.dataset.viewerStatus')}")


def _reconstruct_folder(root: Path) -> tuple[Path, dict[str, Any]]:
    """A folder shaped like `secad reconstruct` output: model.glb with two named cylinders, sketches."""
    folder = root / "shape"
    (folder / "sketches").mkdir(parents=True)
    plate = trimesh.creation.box([1.0, 1.0, 0.3])
    boss = trimesh.creation.cylinder(radius=0.3, height=1.0)
    boss.apply_translation([0.0, 0.0, 0.3])
    # Coloured per primitive as the CAD exporter does (face colours, stored as vertex colours).
    boss.visual = trimesh.visual.ColorVisuals(boss, face_colors=np.tile([230, 120, 40, 255], (len(boss.faces), 1)))
    scene = trimesh.Scene()
    scene.add_geometry(plate, node_name="cylinder_0", geom_name="cylinder_0")
    scene.add_geometry(boss, node_name="cylinder_1", geom_name="cylinder_1")
    scene.export(folder / "model.glb")
    trimesh.util.concatenate([plate, boss]).export(root / "input.ply")
    for index in range(2):
        image = np.zeros((48, 48), dtype=np.uint8)
        image[8:40, 8 + index * 4 : 40] = 255
        Image.fromarray(image).save(folder / "sketches" / f"sketch_{index}.png")
    report = {
        "name": "plate_with_boss",
        "input": str(root / "input.ply"),
        "num_primitives": 2,
        "valid": True,
        "timings": {"prepare": 1.25, "finetune": 12.5, "convert": 0.75, "evaluate": 0.5, "total": 15.0},
        "metrics": {"cd": 1.2345678, "ecd": 2.5, "nc": 0.875, "num_primitives": 2, "iou": 0.8125, "valid": True},
    }
    (folder / "report.json").write_text(json.dumps(report))
    return folder, report


def test_reconstruct_report_renders_in_chromium(tmp_path: Path, browser: DevTools) -> None:
    folder, report = _reconstruct_folder(tmp_path)
    for name in ("model.FCStd", "model.step", "program.py"):
        (folder / name).write_bytes(b"stand-in")
    page = write_report(folder)
    assert page == folder / "report.html"
    assert (folder / "input.glb").is_file()
    # self-contained: the import map's modules are inline data, not links to a server
    text = page.read_text()
    import_map = json.loads(text.split('<script type="importmap">', 1)[1].split("</script>", 1)[0])
    assert import_map["imports"] and all(url.startswith("data:") for url in import_map["imports"].values())

    _open(browser, page, "document.body.dataset.viewerStatus !== 'loading'")
    assert browser.evaluate("document.body.dataset.viewerStatus") == "ready"
    time.sleep(0.5)
    assert browser.errors() == []
    assert browser.fetched_from_elsewhere() == []

    shown = browser.evaluate(
        "Object.fromEntries([...document.querySelectorAll('#metrics tr[data-key]')]"
        ".map(r => [r.dataset.key, JSON.parse(r.querySelector('td').dataset.value)]))"
    )
    assert shown == report["metrics"]
    timings = browser.evaluate(
        "Object.fromEntries([...document.querySelectorAll('#timings tr[data-stage]')]"
        ".map(r => [r.dataset.stage, JSON.parse(r.querySelector('td').dataset.value)]))"
    )
    assert timings == report["timings"]
    assert browser.evaluate("document.querySelectorAll('.sketches img').length") == 2
    links = browser.evaluate("[...document.querySelectorAll('#files a')].map(a => a.getAttribute('href'))")
    assert links == ["model.FCStd", "model.step", "program.py"]
    assert browser.evaluate("[...document.querySelectorAll('.sketches img')].every(i => i.naturalWidth === 48)")

    box = browser.evaluate(
        "(() => { const r = document.getElementById('viewer').getBoundingClientRect();"
        " return [r.left, r.top, r.right, r.bottom]; })()"
    )
    scale = browser.evaluate("window.devicePixelRatio")
    crop = tuple(int(v * scale) for v in box)
    before = np.asarray(browser.screenshot().crop(crop), dtype=np.float64)
    assert before.std() > 10.0, "the 3D view is blank"
    # Both panes drawn: the left (input) and the right (model) halves each hold a shape.
    half = before.shape[1] // 2
    assert before[:, :half].std() > 5.0 and before[:, half:].std() > 5.0

    toggles = browser.evaluate("document.querySelectorAll('#primitive-toggles input[type=checkbox]').length")
    assert toggles == 2
    swatches = browser.evaluate(
        "[...document.querySelectorAll('#primitive-toggles .swatch')].map(s => s.style.background)"
    )
    assert swatches[1] == "rgb(230, 120, 40)"  # the GLB's own colour of the primitive
    assert swatches[0] != swatches[1]
    browser.evaluate("document.querySelector('#primitive-toggles input[data-primitive=\"1\"]').click()")
    time.sleep(0.3)
    after = np.asarray(browser.screenshot().crop(crop), dtype=np.float64)
    # Hiding a primitive changes the reconstruction's pane and leaves the input's alone.
    assert np.abs(after[:, half:] - before[:, half:]).mean() > 0.5
    assert np.abs(after[:, :half] - before[:, :half]).mean() < 0.05
    assert browser.errors() == []


def test_the_pages_of_a_batch_share_one_copy_of_the_viewer(tmp_path: Path, browser: DevTools) -> None:
    """Two model folders of one batch: each page refers to the shared script instead of holding
    three.js, is a fraction of a self-contained page's size, and still draws offline from disk."""
    first, _ = _reconstruct_folder(tmp_path / "a")
    second, _ = _reconstruct_folder(tmp_path / "b")
    single = write_report(first).stat().st_size
    assets = tmp_path / "report-assets"
    pages = [write_report(folder, shared_assets=assets) for folder in (first, second)]
    assert sorted(path.name for path in assets.iterdir()) == ["three-importmap.js"]
    for page in pages:
        text = page.read_text()
        assert '<script type="importmap">' not in text and "../../report-assets/three-importmap.js" in text
        assert page.stat().st_size < single - 600_000
    _open(browser, pages[1], "document.body.dataset.viewerStatus !== 'loading'")
    assert browser.evaluate("document.body.dataset.viewerStatus") == "ready"
    assert browser.errors() == [] and browser.fetched_from_elsewhere() == []
    assert any(url.endswith("report-assets/three-importmap.js") for url in browser.requested())


def test_bench_report_renders_in_chromium(tmp_path: Path, browser: DevTools) -> None:
    plot = tmp_path / "cd_histogram.png"
    Image.fromarray(np.full((20, 30, 3), 128, dtype=np.uint8)).save(plot)
    rows = [{"name": "a", "cd": 1.5, "valid": True}, {"name": "b", "cd": 2.5, "valid": False}]
    summary = [
        {"method": "ours (mean)", "cd": 2.0, "ecd": 3.0, "nc": 0.8, "num_primitives": 4.5, "iou": 0.7, "valid": 0.5}
    ]
    page = write_bench_report(tmp_path, rows, summary, [plot], shape_reports={"a": "shapes/a/report.html"})
    _open(browser, page, "document.readyState === 'complete'")
    assert browser.errors() == []
    assert browser.evaluate("document.querySelectorAll('#shapes tbody tr').length") == 2
    assert browser.evaluate("document.querySelector('#shapes a').getAttribute('href')") == "shapes/a/report.html"
    assert browser.evaluate("JSON.parse(document.querySelector('#summary td').dataset.value)") == 2.0
    assert browser.evaluate("document.querySelector('.plots img').naturalWidth") == 30


def test_report_without_report_json_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="report.json"):
        write_report(tmp_path)


def test_model_only_report_escapes_names(tmp_path: Path, browser: DevTools) -> None:
    folder = tmp_path / "only_model"
    folder.mkdir()
    trimesh.Scene(geometry={"cylinder_0": trimesh.creation.box()}).export(folder / "model.glb")
    report = {"name": "<script>alert(1)</script>", "metrics": {"cd": 0.5, "num_primitives": None}}
    (folder / "report.json").write_text(json.dumps(report))
    page = write_report(folder)
    assert not (folder / "input.glb").exists()
    assert "<script>alert(1)</script>" not in page.read_text()
    _open(browser, page, "document.body.dataset.viewerStatus !== 'loading'")
    assert browser.evaluate("document.body.dataset.viewerStatus") == "ready"
    assert browser.evaluate("document.querySelector('h1').textContent").endswith("<script>alert(1)</script>")
    assert browser.evaluate("document.querySelectorAll('#primitive-toggles input').length") == 1
    assert (
        browser.evaluate("JSON.parse(document.querySelector('#metrics tr[data-key=num_primitives] td').dataset.value)")
        is None
    )
    assert browser.errors() == []


def test_a_point_cloud_input_shows_as_points(tmp_path: Path, browser: DevTools) -> None:
    from secad.data.pointcloud import write_ply

    folder, report = _reconstruct_folder(tmp_path)
    mesh = trimesh.load(tmp_path / "input.ply", force="mesh")
    points, _ = trimesh.sample.sample_surface(mesh, 5000, seed=np.random.default_rng(0))
    write_ply(tmp_path / "scan.ply", points)
    report["input"] = str(tmp_path / "scan.ply")
    (folder / "report.json").write_text(json.dumps(report))
    page = write_report(folder)
    _open(browser, page, "document.body.dataset.viewerStatus !== 'loading'")
    assert browser.evaluate("document.body.dataset.viewerStatus") == "ready"
    box = browser.evaluate(
        "(() => { const r = document.getElementById('viewer').getBoundingClientRect();"
        " return [r.left, r.top, r.right, r.bottom]; })()"
    )
    scale = browser.evaluate("window.devicePixelRatio")
    shot = np.asarray(browser.screenshot().crop(tuple(int(v * scale) for v in box)), dtype=np.float64)
    left = shot[:, : shot.shape[1] // 2]
    # The input pane shows the points in their own dark colour (0x5a6270), which no surface shading gives.
    near_points_colour = np.abs(left - np.array([90.0, 98.0, 112.0])).max(axis=2) < 12
    assert near_points_colour.sum() > 500
    assert browser.errors() == []
