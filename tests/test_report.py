import base64
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pandas as pd
import pytest
from pipeline_fixture import CHARACTER, GRID_CLIP, pipeline_run  # noqa: F401

from lipsync.errors import InputError
from lipsync.report import (
    PNG_MAGIC,
    ReportInputs,
    Trajectory,
    build_report,
    flatten,
    fmt_value,
    plot_trajectory,
)

EVIL = '<script>alert("x")</script> & Co'


class _Collect(HTMLParser):
    """Every tag with its attributes, and the page's text."""

    def __init__(self):
        super().__init__()
        self.tags, self.text = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def _parse(page):
    c = _Collect()
    c.feed(page)
    return c


def _png(path, seed, shape=(120, 200)):
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((*shape, 3), 255, np.uint8)
    for _ in range(6):
        x, y = rng.integers(0, shape[1]), rng.integers(0, shape[0])
        cv2.circle(img, (int(x), int(y)), int(rng.integers(8, 30)), tuple(int(c) for c in rng.integers(0, 200, 3)), -1)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    Path(path).write_bytes(buf.tobytes())
    return Path(path)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A small but complete run: pictures, a bench JSON, USD/MP4 files, a trajectory, a table."""
    res = tmp_path_factory.mktemp("run") / "results"
    pics = res / "pics"
    pics.mkdir(parents=True)
    rng = np.random.default_rng(3)
    bench = res / "bench" / "synthesis.json"
    bench.parent.mkdir()
    bench.write_text(json.dumps({
        "benchmark": "synthesis", "machine": {"cores": 2, "python": "3.11.7"}, "k": 20,
        "note": "measured <under load>", "short_3s": {"frames": 90000, "seconds": 2.0670869,
                                                       "ms_per_utterance": 2.0670869},
        "render": {"size": [512, 512]}}))
    usd = res / "usd" / "ict_facekit" / "bbaf2n.usdc"
    mp4 = res / "preview" / "ict_facekit" / "bbaf2n.mp4"
    csv = res / "weights" / "ict_facekit" / "bbaf2n.csv"
    for p in (usd, mp4, csv):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"\0" * 16)
    T, K = 75, 6
    weights = np.abs(np.sin(np.linspace(0, 3, T)[:, None] * (1 + np.arange(K)))) / 2
    phones = [(0.0, 0.4, "sil"), (0.4, 0.55, "b"), (0.55, 0.8, "ih"), (0.8, 1.1, "n"), (1.2, 2.5, "aa")]
    t = np.arange(T) / 25.0
    models = {"ict_facekit": {
        "held_out_clips": ["bbaf2n"],
        "methods": {"context": {"weight_rmse": 0.081234, "opening_corr": 0.71, "clips": 20},
                    "step": {"weight_rmse": 0.1512, "opening_corr": 0.42, "clips": 20},
                    f"closed {EVIL}": {"weight_rmse": None, "opening_corr": None, "clips": 20}},
        "example": {"clip": "bbaf2n", "times": t.tolist(), "phones": [list(p) for p in phones],
                    "weights": {"ezzat": weights.tolist()},
                    "opening": {"tracked": (0.3 + 0.2 * np.sin(6 * t)).tolist(), "ezzat": (0.3 + 0.1 * np.sin(6 * t)).tolist()}},
        "models": {"ezzat": {"kind": "ezzat", "params": {"lam": "auto", "lam_grid": [0.01, 0.1, 1.0]},
                             "learned": {"lam_": 0.1, "offset_": -0.02},
                             "cv_results": {"offset": [-0.02, 0.0], "lam": [0.01, 0.1, 1.0],
                                            "rmse": [[0.2, 0.15, 0.3], [0.21, 0.16, 0.31]]}}}}}
    return {
        "report": res / "report" / "report.html",
        "inputs": ReportInputs(
            title=f"Run {EVIL}",
            summary={"config": "abc123", "clips": 200, "date": "2026-12-13"},
            contact_sheet=_png(pics / "contact_sheet.png", 1),
            keyshape_metrics={"n_keyshapes": K, "fit": {"median_residual": 0.01234567}},
            sculpt_sheets={"ict_facekit": _png(pics / "sculpt_ict.png", 2),
                           "performer": _png(pics / "sculpt_perf.png", 3)},
            crossmap_metrics={"ict_facekit": {"weight_rmse": 0.05, "gn_iterations_median": 7}},
            phoneme_plot=_png(pics / "phonemes.png", 4),
            trajectories=[Trajectory("bbaf2n", weights, 25.0, phones, [f"keyshape_{k:02d}" for k in range(K)]),
                          {"id": "rand", "weights": rng.uniform(0, 1, (30, 3)), "fps": 30.0}],
            models=models,
            chosen_model="context",
            bench=[bench],
            utterances=[
                {"id": "bbaf2n", "character": "ict_facekit", "text": f"bin blue {EVIL}", "usd": usd,
                 "preview": mp4, "links": {"weights CSV": csv}},
                {"id": "gone", "character": "ict_facekit", "usd": res / "usd" / "ict_facekit" / "gone.usdc"},
            ],
        ),
    }


@pytest.fixture(scope="module")
def report(inputs):
    path = build_report(inputs["report"], inputs["inputs"])
    return path, path.read_text(encoding="utf-8")


def test_images_are_png_data_uris(report):
    _, page = report
    imgs = [a for t, a in _parse(page).tags if t == "img"]
    # contact sheet, 2 sculpt sheets, the models' opening plot, the ezzat weights and CV plots,
    # phoneme plot, 2 trajectories
    assert len(imgs) == 9
    for attrs in imgs:
        src = attrs["src"]
        assert src.startswith("data:image/png;base64,")
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data.startswith(PNG_MAGIC)
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 50 and img.std() > 5
        assert attrs["alt"]


def test_links_are_relative_and_exist(report):
    path, page = report
    tags = _parse(page).tags
    targets = [a["href"] for t, a in tags if t == "a" and not a["href"].startswith("#")]
    targets += [a["src"] for t, a in tags if t == "video"]
    assert len(targets) == 4  # USD, MP4 link, weights CSV, <video>
    for href in targets:
        assert not href.startswith(("/", "file:", "http:", "https:")), href
        assert (path.parent / unquote(href)).is_file(), href
    assert "../usd/ict_facekit/bbaf2n.usdc" in targets
    assert "../preview/ict_facekit/bbaf2n.mp4" in targets
    assert "gone.usdc missing" in page


def test_self_contained(report):
    _, page = report
    tags = _parse(page).tags
    assert not [t for t, a in tags if t in ("script", "link", "iframe")]
    assert "http://" not in page and "https://" not in page
    assert "@import" not in page and "url(" not in page


def test_text_is_escaped(report):
    _, page = report
    assert "<script>" not in page
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; Co" in page
    text = "".join(_parse(page).text)
    assert f"Run {EVIL}" in text and f"bin blue {EVIL}" in text and f"closed {EVIL}" in text
    assert "measured <under load>" in text


def test_tables(report):
    _, page = report
    text = " ".join(_parse(page).text)
    # the models' table: 4 significant digits, None as n/a, the animating model marked
    for s in ("method", "context (animates)", "0.08123", "0.1512", "n/a", "weight_rmse", "learned.lam_"):
        assert s in text
    # bench flattened to dotted keys
    for s in ("short_3s.ms_per_utterance", "2.067", "cores 2, python 3.11.7", "render.size", "512, 512"):
        assert s in text
    assert "fit.median_residual" in text and "0.01235" in text
    assert "gn_iterations_median" in text


def test_dict_and_keywords(tmp_path, inputs):
    src = inputs["inputs"]
    out = build_report(tmp_path / "r.html", {"title": "from a dict", "contact_sheet": src.contact_sheet},
                       bench={"custom": {"a": {"b": 1.5}}})
    page = out.read_text()
    assert "from a dict" in page and "a.b" in page and page.count("<img ") == 1
    assert 'id="models"' not in page and 'id="utterances"' not in page


def test_empty_report(tmp_path):
    page = build_report(tmp_path / "r.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and "<section" not in page


def test_fmt_and_flatten():
    assert fmt_value(float("nan")) == "n/a" and fmt_value(None) == "n/a"
    assert fmt_value(3) == "3" and fmt_value(0.000123456) == "0.0001235" and fmt_value(True) == "True"
    assert fmt_value([1, 0.123456, "a"]) == "1, 0.1235, a" and fmt_value(float("inf")) == "inf"
    assert flatten({"a": {"b": {"c": 1}, "d": 2}, "e": {}}) == {"a.b.c": 1, "a.d": 2, "e": {}}


def test_plot_trajectory_png():
    W = np.random.default_rng(0).uniform(0, 1, (50, 12))
    data = plot_trajectory(W, 25, [(0, 1.0, "aa"), (1.0, 2.0, "b")], title="x")
    assert data.startswith(PNG_MAGIC)


def test_error_unknown_field(tmp_path):
    with pytest.raises(InputError, match=r"unknown report inputs \['contactsheet'\]"):
        build_report(tmp_path / "r.html", contactsheet="x.png")
    assert not list(tmp_path.iterdir())


def test_error_missing_picture(tmp_path):
    with pytest.raises(InputError, match="cannot read the contact sheet") as exc:
        build_report(tmp_path / "r.html", contact_sheet=tmp_path / "nope.png")
    assert "nope.png" in str(exc.value)
    assert not (tmp_path / "r.html").exists()


def test_error_not_png(tmp_path):
    jpg = tmp_path / "sheet.png"
    jpg.write_bytes(b"\xff\xd8\xff\xe0 not a png")
    with pytest.raises(InputError, match="sculpt sheet of ict is not a PNG"):
        build_report(tmp_path / "r.html", sculpt_sheets={"ict": jpg})
    assert not (tmp_path / "r.html").exists()


def test_error_bench_not_json(tmp_path):
    bad = tmp_path / "b.json"
    bad.write_text("{oops")
    with pytest.raises(InputError, match="benchmark file is not JSON") as exc:
        build_report(tmp_path / "r.html", bench=[bad])
    assert "b.json" in str(exc.value)
    bad.write_text("[1, 2]")
    with pytest.raises(InputError, match="does not hold a JSON object"):
        build_report(tmp_path / "r.html", bench=[bad])
    with pytest.raises(InputError, match="cannot read the benchmark"):
        build_report(tmp_path / "r.html", bench=[tmp_path / "none.json"])
    assert not (tmp_path / "r.html").exists()


def test_error_utterance_without_id(tmp_path):
    with pytest.raises(InputError, match="no 'id'"):
        build_report(tmp_path / "r.html", utterances=[{"usd": "a.usdc"}])


@pytest.mark.parametrize(
    "weights, fps, names, phones, what",
    [
        (np.ones(5), 25, None, None, "shape"),
        (np.full((5, 2), np.nan), 25, None, None, "non-finite"),
        (np.ones((5, 2)), 0, None, None, "fps"),
        (np.ones((5, 2)), 25, ["a"], None, "1 names for 2"),
        (np.ones((5, 2)), 25, None, [(0.5, 0.2, "aa")], "ends before it starts"),
    ],
)
def test_error_bad_trajectory(tmp_path, weights, fps, names, phones, what):
    with pytest.raises(InputError, match=what) as exc:
        build_report(tmp_path / "r.html", trajectories=[Trajectory("utt9", weights, fps, phones, names)])
    assert "utt9" in str(exc.value)
    assert not (tmp_path / "r.html").exists()


# --------------------------------------------------------------------------- headless Chromium

_CHECK = (
    "<script>window.addEventListener('load', function () {"
    " var imgs = Array.prototype.slice.call(document.images);"
    " var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); });"
    " var m = document.createElement('pre'); m.id = 'imgcheck';"
    " m.textContent = 'IMGCHECK ' + imgs.length + ' ' + bad.length;"
    " document.body.appendChild(m); });</script>"
)


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("headless Chromium not installed (Debian: apt-get install chromium)")
    return exe


def _run_chromium(exe, profile, url, *args):
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--virtual-time-budget=5000",
           *args, url]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def _image_check(exe, probe, profile, page):
    """(images, broken) counted by the browser itself after the page's load event."""
    probe.write_text(page.replace("</body>", _CHECK + "</body>"), encoding="utf-8")
    out = _run_chromium(exe, profile, probe.as_uri(), "--dump-dom")
    found = [line for line in out.stdout.splitlines() if "IMGCHECK " in line]
    assert found, f"no image check in Chromium's DOM dump; stderr: {out.stderr[-2000:]}"
    n, bad = found[-1].split("IMGCHECK ", 1)[1].split("<")[0].split()
    return int(n), int(bad)


def test_chromium_loads_every_image(tmp_path, report):
    exe = _chromium()
    path, page = report
    # the probe sits in the report's folder so that relative links resolve as in the report
    probe = path.parent / "probe.html"
    try:
        assert _image_check(exe, probe, tmp_path / "p1", page) == (9, 0)
        # the same check on a broken picture must fail
        broken = page.replace("data:image/png;base64,", "data:image/png;base64,AAAA", 1)
        assert _image_check(exe, probe, tmp_path / "p2", broken) == (9, 1)
    finally:
        probe.unlink(missing_ok=True)


def test_chromium_screenshot_not_blank(tmp_path, report):
    import cv2

    exe = _chromium()
    path, _ = report
    shot = tmp_path / "shot.png"
    out = _run_chromium(exe, tmp_path / "profile", path.as_uri(), f"--screenshot={shot}", "--window-size=1280,2000",
                        "--hide-scrollbars")
    assert shot.is_file(), out.stderr[-2000:]
    img = cv2.imread(str(shot))
    assert img.shape[:2] == (2000, 1280)
    # the dark header band, then content: many distinct colours (pictures), not one flat page
    assert img[:40].mean() < 120
    assert img.std() > 20
    assert len(np.unique(img.reshape(-1, 3)[::7], axis=0)) > 200
    # contact sheet and further pictures reach down the page: no empty lower half
    assert (np.abs(img[1000:].astype(int) - 255).sum(axis=2) > 30).mean() > 0.01


# --------------------------------------------------------------------------- the 3D player


def test_player_cells_and_script(tmp_path, inputs):
    from lipsync.player import PLAYER_SCRIPT, write_glb_script

    res = tmp_path / "results"
    glb = res / "gltf" / "ict_facekit" / "bbaf2n.glb"
    glb.parent.mkdir(parents=True)
    glb.write_bytes(b"glTF" + b"\0" * 16)
    write_glb_script(glb)
    bundle = tmp_path / "player.js"
    bundle.write_text("window.lipsyncPlayer = {};\n")
    rows = [{"id": "bbaf2n", "character": "ict_facekit", "gltf": glb},
            {"id": "gone", "character": "ict_facekit", "gltf": res / "gltf" / "ict_facekit" / "gone.glb"}]
    page = build_report(res / "report.html", utterances=rows, player_script=bundle).read_text()
    tags = _parse(page).tags
    players = [a for t, a in tags if t == "div" and a.get("class") == "player"]
    assert players == [{"class": "player", "id": "3d-ict_facekit-bbaf2n", "data-glb": "gltf/ict_facekit/bbaf2n.glb",
                        "data-script": "gltf/ict_facekit/bbaf2n.glb.js"}]
    assert "gone.glb missing" in page
    scripts = [a for t, a in tags if t == "script"]
    assert scripts == [{}]  # one inline script, nothing fetched at load
    assert f'"{PLAYER_SCRIPT}"' in page and "http" not in page
    assert (res / PLAYER_SCRIPT).read_text() == bundle.read_text()
    # without the bundle the .glb is only linked
    page = build_report(res / "plain.html", utterances=rows).read_text()
    assert 'class="player"' not in page and "<script" not in page and 'href="gltf/ict_facekit/bbaf2n.glb"' in page


def test_error_player_bundle_missing(tmp_path):
    with pytest.raises(InputError, match="3D player is not built") as exc:
        build_report(tmp_path / "r.html", player_script=tmp_path / "none.js")
    assert "none.js" in str(exc.value)
    assert not (tmp_path / "r.html").exists()


# Chromium's own notes on its software GL (not the page's): left out of the console check
_BROWSER_NOTES = ("GL Driver Message", "software WebGL", "GPU stall")


def _open_player(exe, profile, url, *args):
    """Chromium on ``url`` (a #play= address); (stdout, the page's console lines)."""
    out = _run_chromium(exe, profile, url, "--enable-unsafe-swiftshader", "--enable-logging=stderr", "--v=0",
                        "--window-size=1280,2400", "--hide-scrollbars", *args)
    console = [line for line in out.stderr.splitlines()
               if ":CONSOLE" in line and not any(note in line for note in _BROWSER_NOTES)]
    return out, console


def _player_state(dom, ident):
    tag = re.search(r'<div class="player" id="%s"[^>]*>' % re.escape(ident), dom)
    assert tag, "the player is not in the page"
    return dict(re.findall(r'data-([a-z]+)="([^"]*)"', tag.group(0)))


def test_player_plays_the_line_in_chromium(tmp_path, pipeline_run):  # noqa: F811
    """The report opened from disk: the player loads the .glb's twin, shows the face, and the mouth
    moves between two playback times as the trajectory says; no console message."""
    import cv2

    from lipsync.gltf_export import read_glb

    exe = _chromium()
    results = pipeline_run.results
    ident = f"3d-{CHARACTER}-grid_{GRID_CLIP}"
    glb = read_glb(results / "gltf" / CHARACTER / f"grid_{GRID_CLIP}.glb")
    # two times: a still frame, and the frame whose mouth is farthest from it
    a = 6
    moved = np.abs(np.einsum("tk,knd->tnd", glb["weights"] - glb["weights"][a], glb["offsets"])).max(axis=(1, 2))
    b = int(np.argmax(moved))
    times = [a / glb["extras"]["fps"], b / glb["extras"]["fps"]]
    url = f"{(results / 'report.html').as_uri()}#play={ident}&t="

    out, console = _open_player(exe, tmp_path / "p0", url + f"{times[0]:.4f}", "--dump-dom")
    state = _player_state(out.stdout, ident)
    assert state["state"] == "ready", (state, out.stderr[-3000:])
    assert abs(float(state["time"]) - times[0]) < 1e-3 and state["frames"] == str(len(glb["weights"]))
    assert console == []
    x, y, w, h = map(int, state["rect"].split(","))

    shots = []
    for k, t in enumerate(times):
        shot = tmp_path / f"shot{k}.png"
        out, console = _open_player(exe, tmp_path / f"p{k + 1}", url + f"{t:.4f}", f"--screenshot={shot}")
        assert shot.is_file(), out.stderr[-2000:]
        assert console == []
        shots.append(cv2.imread(str(shot))[y + 2:y + h - 2, x + 2:x + w - 2].astype(int))  # inside the border
    # the canvas shows the face: lit pixels of many shades on the dark background
    background = np.array([0x33, 0x2A, 0x24])  # BGR of the player's background
    face = np.abs(shots[0] - background).sum(axis=2) > 40
    assert 0.1 < face.mean() < 0.9
    assert len(np.unique(shots[0][face] // 8, axis=0)) > 30
    # the two times differ, mostly in the lower part of the face (the mouth and jaw; the performer's
    # key-shapes also move the face outline a little)
    changed = np.abs(shots[1] - shots[0]).sum(axis=2) > 30
    assert changed.sum() > 500
    rows = np.flatnonzero(face.any(axis=1))
    middle = rows[0] + 0.5 * (rows[-1] - rows[0])
    ys = np.nonzero(changed)[0]
    assert (ys > middle).mean() > 0.7, (rows[[0, -1]], np.percentile(ys, [5, 50, 95]))


def test_player_fetches_the_glb_from_a_server(tmp_path, pipeline_run):  # noqa: F811
    import functools
    import http.server
    import threading

    exe = _chromium()
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(pipeline_run.results))
    handler.log_message = lambda *args: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        ident = f"3d-{CHARACTER}-line_text"
        url = f"http://127.0.0.1:{server.server_address[1]}/report.html#play={ident}&t=0.5"
        out, console = _open_player(exe, tmp_path / "p", url, "--dump-dom")
    finally:
        server.shutdown()
    assert _player_state(out.stdout, ident)["state"] == "ready", out.stderr[-3000:]
    assert console == []


def test_sequence_model_validation_curve_plot():
    from lipsync.report_models import plot_cv

    cv = {"loss": "lip mm2", "epoch": [100, 200, 300], "validation_loss": [2.0, 1.5, 1.4],
          "phone_validation_loss": [2.2, 2.1, 2.3]}
    png = plot_cv({"kind": "sequence", "cv_results": cv})
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot_cv({"kind": "sequence", "cv_results": {**cv, "epoch": []}}) is None   # no validation clips
