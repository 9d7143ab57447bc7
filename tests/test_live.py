"""The avatar live in the browser (`--serve`): a replayed synthetic performance drives a VRM in Debian's chromium
(headless, WebGL on SwiftShader), the page applies each frame's weights and head turn as the session tracked
them, its jaw opens in the picture when the track's does, pages come and go without the session noticing, and
the server answers only its own page."""

import http.client
import threading
import time

import cv2
import numpy as np
import pytest

from rgbd_retarget.app.sessions.live import LiveOutput, LiveServer, message
from rgbd_retarget.app.sessions.session import Session
from rgbd_retarget.tracking.capture.sources import open_replay
from rgbd_retarget.tracking.capture.synthetic import Synthetic, write_synthetic
from rgbd_retarget.tracking.tracker import Tracker


@pytest.fixture(scope="module")
def performance(ict, tmp_path_factory):
    """3 s of the synthetic performer whose jaw opens past 0.4 in the second half."""
    folder = tmp_path_factory.mktemp("live") / "rec"
    write_synthetic(folder, Synthetic(ict, frames=90, seed=5))
    return folder


class Records:
    """An output that keeps every record it is given (the session's other output)."""

    picture = None

    def __init__(self):
        self.records = {}

    def write(self, item):
        self.records[item["record"]["frame"]] = item["record"]

    def close(self):
        pass


def in_background(session) -> tuple[threading.Thread, dict]:
    done = {}
    thread = threading.Thread(target=lambda: done.setdefault("stats", session.run()), daemon=True)
    thread.start()
    return thread, done


def open_page(browser, server, query=""):
    page = browser.new_page(viewport={"width": 480, "height": 480})
    outside = []
    page.on("request", lambda r: r.url.startswith((server.url, "blob:", "data:")) or outside.append(r.url))
    page.goto(server.url + query)
    page.wait_for_function("window.viewer && window.viewer.ready && window.viewer.live.connected", timeout=120_000)
    return page, outside


def mouth_change(page) -> int:
    """Pixels that change when the held frame's jawOpen is set to 0: how open the page shows its jaw."""
    def shot():
        page.evaluate("window.viewer.frame()")
        return cv2.imdecode(np.frombuffer(page.locator("#view").screenshot(), np.uint8), cv2.IMREAD_COLOR).astype(int)

    held = shot()
    page.evaluate("window.viewer.setWeight('jawOpen', 0)")
    shut = shot()
    return int((np.abs(held - shut).sum(axis=2) > 30).sum())


# the page keeps, draws and holds the first frame it gets whose jawOpen is in one of the windows
HOLD_WHEN = """(windows) => {
  window.viewer.live.holdIf = (frame) => {
    const found = windows.find(([label, low, high]) => frame.weights.jawOpen >= low && frame.weights.jawOpen <= high);
    return found ? found[0] : null;
  };
}"""


def test_a_replayed_performance_drives_a_vrm_in_the_page(ict, augmented, browser, performance):
    server = LiveServer(augmented["vrm1"][0], "127.0.0.1:0")
    try:
        page, outside = open_page(browser, server)
        records = Records()
        output = LiveOutput(server)
        # every frame at half the camera's pace: the frames with the jaw open are all tracked, sent and on screen
        # long enough for a look
        source = open_replay(performance, speed=0.5)
        # a frame with the jaw open and one with it shut, each held by the page as it draws it (looking for them
        # from here missed them on a busy machine)
        windows = [["open", 0.25, 1.0], ["shut", 0.0, 0.06]]
        page.evaluate(HOLD_WHEN, windows)
        thread, done = in_background(Session(source, Tracker(ict), [output, records], None, every_frame=True,
                                             report=None))
        changes, held = {}, set()
        while len(changes) < 2:
            page.wait_for_function("window.viewer.live.hold", timeout=60_000)
            label = page.evaluate("window.viewer.live.hold")
            held.add(page.evaluate("window.viewer.live.last.frame"))
            # the kinds still to see from now on: a frame of one that comes during the look is kept for the next
            page.evaluate(HOLD_WHEN, [w for w in windows if w[0] not in changes and w[0] != label])
            changes[label] = mouth_change(page)
            page.evaluate("window.viewer.live.hold = false")
        page.evaluate("window.viewer.live.holdIf = null")
        thread.join(timeout=60)
        stats = done["stats"]
        newest = max(records.records)  # the page draws the session's last frame, whatever it skipped before
        page.wait_for_function(f"window.viewer.live.last && window.viewer.live.last.frame === {newest}", timeout=10_000)
        log = page.evaluate("window.viewer.live.log")
        assert not outside
    finally:
        server.close()
    assert stats.out == len(records.records) and output.published == stats.out
    # the frames the page drew: as many as SwiftShader, on the CPU, keeps up with between the holds (4 on a busy
    # machine), but always the two it held and the session's last
    assert held | {newest} <= {shown["frame"] for shown in log}
    compared = 0
    for shown in log:
        sent = message(records.records[shown["frame"]], 0.0, 0.0)
        for name, value in shown["weights"].items():
            assert value == pytest.approx(sent["weights"][name], abs=1e-3), (shown["frame"], name)
            compared += 1
        if sent["head"] is not None:
            sign = 1.0 if np.dot(shown["head"], sent["head"]) >= 0 else -1.0  # q and -q are one turn
            np.testing.assert_allclose(np.multiply(sign, shown["head"]), sent["head"], atol=1e-3)
    assert compared > 20 * len(log)  # the ARKit expressions of the VRM, every frame
    # the held frame's open jaw is most of what its mouth shows (jawOpen 0.03 alone changes ~600 pixels here)
    assert changes.get("open", 0) > 3000 and changes.get("shut", 10**6) < 0.5 * changes["open"], changes


def test_pages_come_and_go_without_the_session_noticing(ict, augmented, browser, performance):
    """Two pages at once; one killed mid-session, then reloaded: the session's other output gets every frame,
    both pages get the stream, and the reloaded page picks it up within a second of being ready."""
    server = LiveServer(augmented["vrm1"][0], "127.0.0.1:0")
    try:
        preview, _ = open_page(browser, server)
        obs, outside = open_page(browser, server, "?overlay&size=320x320")
        records = Records()
        output = LiveOutput(server)
        # 30 s: the performance at a tenth of the camera's pace, so a page has time to load again mid-session (at
        # a fifth, a busy machine's session ended first)
        session = Session(open_replay(performance, speed=0.1), Tracker(ict), [output, records], None, report=None)
        thread, done = in_background(session)
        obs.wait_for_function("window.viewer.live.drawn >= 3", timeout=30_000)
        obs.close()  # killed mid-session
        obs, again = open_page(browser, server, "?overlay&size=320x320")
        ready = time.perf_counter()
        alive = thread.is_alive()
        assert alive, "the session ended before the page was loaded again: make the performance longer"
        before = obs.evaluate("window.viewer.live.received")
        obs.wait_for_function(f"window.viewer.live.received > {before}", timeout=5_000)
        picked_up = time.perf_counter() - ready
        thread.join(timeout=60)
        stats = done["stats"]
        received = preview.evaluate("window.viewer.live.received")
        transparent = obs.evaluate("getComputedStyle(document.body).backgroundColor")
        assert not outside and not again
    finally:
        server.close()
    assert picked_up < 1.0
    assert len(records.records) == stats.out == output.published and stats.out + stats.dropped == stats.frames_in
    assert received >= 0.8 * stats.out  # the preview saw the stream all along
    summary = stats.summary()["outputs"][output.label]
    assert summary["viewers"] == 3 and summary["most_at_once"] == 2
    assert transparent == "rgba(0, 0, 0, 0)"


def test_the_server_answers_only_its_own_page(augmented):
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    server = LiveServer(augmented["glb"][0], "127.0.0.1:0")
    try:
        def get(path, host):
            conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
            conn.request("GET", path, headers={"Host": host})
            status = conn.getresponse().status
            conn.close()
            return status

        own = f"127.0.0.1:{server.port}"
        assert get("/", own) == 200 and get("/avatar.glb", f"localhost:{server.port}") == 200
        assert get("/", f"attacker.example:{server.port}") == 403  # a page elsewhere rebinding its name
        assert get("/../pyproject.toml", own) == 404 and get("/lib/three/../../package.json", own) == 404
        with connect(f"ws://{own}/stream", origin=f"http://{own}", open_timeout=10):
            pass
        with pytest.raises(InvalidStatus, match="403"):
            connect(f"ws://{own}/stream", origin="http://attacker.example", open_timeout=10)
        with pytest.raises(InvalidStatus, match="403"):
            connect(f"ws://{own}/stream", open_timeout=10)  # no Origin: not a page at all
    finally:
        server.close()


def test_replay_serve_from_the_command_line(augmented, performance, capsys):
    """`retarget replay REC --rig FILE --serve HOST:PORT` streams alone (no picture output) and counts its page."""
    from rgbd_retarget.app.cli import main

    assert main(["replay", str(performance), "--rig", str(augmented["glb"][0]), "--serve", "127.0.0.1:0",
                 "--every-frame", "--no-calibrate"]) == 0
    out = capsys.readouterr().out
    assert "the avatar live: http://127.0.0.1:" in out and "?overlay" in out
    assert "published 90, viewers 0" in out and "shown 90 (30.0/s)" in out
    assert main(["replay", str(performance), "--rig", str(augmented["glb"][0]), "--serve", "0.0.0.0:8765"]) == 2
    assert "not every address" in capsys.readouterr().err
