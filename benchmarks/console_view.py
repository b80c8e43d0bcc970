"""The operator's view in headless Chromium: Detect latency, bytes per Detect, the live view during Execute.

    python -m benchmarks.console_view --detects 5 --json benchmarks/results/console-view.json

The console runs in this process (a ``Session`` on the crafted scene the browser tests use: a red
cube, a blue ball, a yellow cylinder; the default embedded model) behind its viser GUI; Debian's
Chromium (``/usr/bin/chromium``, driven by Playwright, never downloaded) opens it as an operator
would. Measured:

- ``detect``: Detect click -> the page's status line says the grasps are planned ("grasps valid":
  detections drawn, the first one selected, its grasps listed), for ``--detects`` Detects on
  alternating queries, each after an empty-query Detect that resets the status at once (as the
  browser tests time it). The first Detect after start-up is reported on its own
  (``first_detect_s``), and the time from server start to the page being ready.
- ``bytes_per_detect``: every websocket frame the page received from the Detect click until one
  second after the status arrived, summed (and split by viser message type, from the frames
  themselves: zstd msgpack + raw buffers, the viser 1.1 wire format).
- ``execute``: during one pick, in the page: camera image updates shown (``<img>`` src changes,
  counted by a MutationObserver) per second of the page's execute window (status "Executing" ->
  "Pick ..."); arm poses sent per second (robot link transforms in the frames, by the server's own
  timestamps, between the session's Busy and PickFinished events); and how fast the page answers a
  click meanwhile (a folder header clicked every ~150 ms: input timestamp -> after the next paint,
  measured in the page, plus the Event Timing API's durations of clicks over 16 ms). Also in the
  page: the frames in which it drew its 3D view (``frames_3d_per_s``; every WebGL draw call marks
  the animation frame it runs in), so ``arm_poses_shown_per_s_at_most`` is the fewer of poses sent
  and 3D frames drawn: a pose that arrives while a frame is being drawn is replaced by the next one.
  ``cores_used``: CPU per process kind during the pick (this process, which holds the console;
  Chromium's renderer, GPU process and browser), where the machine's two cores go.

``--page-query fixedDpr=0.5`` opens the page with viser's own setting that draws the 3D view at
half the screen's resolution (a quarter of the pixels), for comparing what the pixels cost.

The machine is shared: the JSON records the load average beside every number. Medians are reported;
nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import statistics
import tempfile
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any

from benchmarks._report import write_report
from benchmarks.browser import CHROMIUM, field_input, launch_chromium

if TYPE_CHECKING:
    from console.gui import ConsoleGui
    from console.session import Session

CRAFTED = (("cube", "red"), ("ball", "blue"), ("cylinder", "yellow"))
QUERIES = ("the red cube", "red cube", "the red block", "a red cube", "red cube", "blue ball", "the yellow cylinder")
SETTLE_S = 1.0

PAGE_PROBE = r"""
() => {
  const bench = { src: [], status: [], clicks: [], events: [] };
  window.__bench = bench;
  const statusText = () => {
    for (const p of document.querySelectorAll("p")) {
      const t = p.innerText || "";
      if (t.startsWith("Status:") || t.startsWith("Error:")) return t;
    }
    return "";
  };
  let last = statusText();
  new MutationObserver((records) => {
    const t = performance.now();
    for (const r of records) {
      if (r.type === "attributes" && r.target.tagName === "IMG") bench.src.push(t);
      if (r.type === "childList") {
        for (const n of r.addedNodes) {
          if (n.tagName === "IMG") bench.src.push(t);
          else if (n.querySelectorAll) n.querySelectorAll("img").forEach(() => bench.src.push(t));
        }
      }
    }
    const s = statusText();
    if (s !== last) { last = s; bench.status.push([t, s]); }
  }).observe(document.body, { subtree: true, childList: true, attributes: true, attributeFilter: ["src"], characterData: true });
  document.addEventListener("click", (e) => {
    const t0 = e.timeStamp;
    requestAnimationFrame(() => setTimeout(() => bench.clicks.push(performance.now() - t0), 0));
  }, true);
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries()) bench.events.push([e.name, e.duration]);
    }).observe({ type: "event", durationThreshold: 16 });
  } catch (err) { bench.events_error = String(err); }
  return true;
}
"""


FRAME_PROBE = r"""
(() => {
  // Timestamps of the frames in which the page drew its 3D view: each draw call marks the animation
  // frame it runs in (the viser client renders inside requestAnimationFrame callbacks).
  const frames = [];
  window.__frames3d = frames;
  let current = null, counted = null;
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (callback) => raf((t) => {
    current = t;
    try { return callback(t); } finally { current = null; }
  });
  const mark = () => {
    if (current !== null && current !== counted) { counted = current; frames.push(performance.now()); }
  };
  for (const proto of [WebGLRenderingContext.prototype, WebGL2RenderingContext.prototype]) {
    for (const name of ["drawElements", "drawArrays", "drawElementsInstanced", "drawArraysInstanced"]) {
      const original = proto[name];
      if (typeof original !== "function") continue;
      proto[name] = function (...args) { mark(); return original.apply(this, args); };
    }
  }
})();
"""


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def cpu_seconds() -> dict[str, float]:
    """CPU seconds (user + system) used so far by this process (the console's session, its GUI server
    and Playwright's client) and by the browser's processes, by name (Chromium's renderer, GPU process,
    browser): where the two cores go during a pick."""
    import psutil

    me = psutil.Process()
    out: defaultdict[str, float] = defaultdict(float)
    times = me.cpu_times()
    out["python"] = times.user + times.system
    for child in me.children(recursive=True):
        try:
            times = child.cpu_times()
            cmdline = " ".join(child.cmdline())
        except psutil.Error:
            continue
        kind = re.search(r"--type=([a-z-]+)", cmdline)
        name = f"chromium:{kind.group(1)}" if kind else ("chromium:browser" if "chrom" in child.name() else child.name())
        out[name] += times.user + times.system
    return dict(out)


def cpu_delta(before: dict[str, float], after: dict[str, float], seconds: float) -> dict[str, float]:
    """Cores used per process kind between two :func:`cpu_seconds` readings over ``seconds``."""
    return {k: round((after.get(k, 0.0) - before.get(k, 0.0)) / seconds, 2) for k in sorted(after) if seconds > 0}


def crafted_cell() -> Any:
    """The browser tests' crafted scene (a red cube, a blue ball, a yellow cylinder), seed 3."""
    from sim import SceneSpec, SimWorld, find_entries

    names = []
    for category, colour in CRAFTED:
        entries = sorted(find_entries(category=category, color=colour, graspable=True), key=lambda e: e.name)
        names.append(entries[0].name)
    return SimWorld(SceneSpec(seed=3, num_objects=len(names), entries=tuple(names)))


# ------------------------------------------------------------------------------------- the wire
@dataclass
class Frame:
    received: float  # perf_counter when Playwright handed it over
    nbytes: int
    payload: bytes
    _decoded: tuple[float, list[dict[str, Any]]] | None = field(default=None, repr=False)
    buffer_lengths: list[int] = field(default_factory=list, repr=False)

    def decode(self) -> tuple[float, list[dict[str, Any]]]:
        """(server timestamp, messages): viser 1.1's frame is [inner size][compressed size][zstd
        msgpack][raw buffers]; the msgpack holds the messages and the server's perf_counter."""
        if self._decoded is None:
            import msgspec
            import zstandard

            inner_size = int.from_bytes(self.payload[0:8], "little")
            compressed = int.from_bytes(self.payload[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(self.payload[16:16 + compressed], max_output_size=inner_size)
            body = msgspec.msgpack.decode(inner)
            self.buffer_lengths = [int(n) for n in body.get("binaryBufferLengths", ())]
            self._decoded = (float(body["timestampSec"]), list(body["messages"]))
        return self._decoded

    @property
    def server_time(self) -> float:
        return self.decode()[0]


class Wire:
    """Every websocket frame the page receives."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self._lock = threading.Lock()

    def attach(self, page: Any) -> None:
        def on_socket(ws: Any) -> None:
            ws.on("framereceived", self._add)

        page.on("websocket", on_socket)

    def _add(self, payload: bytes | str) -> None:
        data = payload.encode() if isinstance(payload, str) else bytes(payload)
        with self._lock:
            self.frames.append(Frame(time.perf_counter(), len(data), data))

    def between(self, start: float, end: float) -> list[Frame]:
        with self._lock:
            frames = list(self.frames)
        return [f for f in frames if start <= f.server_time <= end]


def _binary_indices(value: Any) -> list[int]:
    """The raw-buffer placeholders ({"__binary_index": i, ...}) inside one decoded message."""
    if isinstance(value, dict):
        if "__binary_index" in value:
            return [int(value["__binary_index"])]
        return [i for v in value.values() for i in _binary_indices(v)]
    if isinstance(value, (list, tuple)):
        return [i for v in value for i in _binary_indices(v)]
    return []


def message_bytes(frames: list[Frame]) -> dict[str, int]:
    """Bytes on the wire per viser message type: each message's raw buffers (images, clouds, meshes)
    plus its share of the frame's compressed msgpack (in proportion to its uncompressed size)."""
    import msgspec

    out: Counter[str] = Counter()
    for frame in frames:
        _, messages = frame.decode()
        lengths = frame.buffer_lengths
        packed = [len(msgspec.msgpack.encode(m)) for m in messages]
        meta = frame.nbytes - sum(lengths)
        total = sum(packed) or 1
        for message, size in zip(messages, packed, strict=True):
            own = sum(lengths[i] for i in _binary_indices(message) if i < len(lengths))
            out[str(message.get("type", "?"))] += own + round(meta * size / total)
    return dict(out.most_common())


# ------------------------------------------------------------------------------------- the page
def status_text(page: Any) -> str:
    locator = page.locator("p", has_text="Status:").or_(page.locator("p", has_text="Error:"))
    return str(locator.first.inner_text())


def wait_status(page: Any, needle: str, timeout_s: float = 60.0, poll_ms: int = 20) -> str:
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = status_text(page)
        if needle.lower() in text.lower():
            return text
        page.wait_for_timeout(poll_ms)
    raise TimeoutError(f"status never showed {needle!r}; last: {text!r}")


_QUERY_ON_SERVER: list[Callable[[], str]] = []
"""How to read the query box's value on the server (set by main)."""


def set_query(page: Any, text: str) -> None:
    """Type the query (no Enter: the Detect click is what is timed), and wait until the server has
    it. viser's client sends input through one throttled slot (one message per 50 ms, the latest
    wins), so a click that follows too soon can replace the text's update; on a busy page (software
    WebGL) "too soon" can be hundreds of milliseconds: hence the wait, and the pause after it."""
    field_input(page, "Query").fill(text)
    deadline = time.monotonic() + 10
    while _QUERY_ON_SERVER and _QUERY_ON_SERVER[0]() != text and time.monotonic() < deadline:
        page.wait_for_timeout(20)
    if _QUERY_ON_SERVER and _QUERY_ON_SERVER[0]() != text:
        raise RuntimeError(f"the server never got the query {text!r} the page shows (it has {_QUERY_ON_SERVER[0]()!r})")
    page.wait_for_timeout(60)  # and let the throttle's window pass


def detect_button(page: Any) -> Any:
    return page.get_by_role("button", name="Detect", exact=True)


def timed_detect(page: Any, wire: Wire, query: str, gui: ConsoleGui | None = None) -> dict[str, Any]:
    set_query(page, "")
    detect_button(page).click()
    wait_status(page, "empty")
    set_query(page, query)
    loadavg = load()
    timeline: list[tuple[str, float]] = []
    unsubscribe = gui.session.subscribe(lambda e: timeline.append((e.kind, time.perf_counter()))) if gui else None
    if gui is not None:
        gui.draw_stats(reset=True)
    started = time.perf_counter()
    detect_button(page).click()
    try:
        wait_status(page, "grasps valid")
    except TimeoutError as exc:
        on_server = _QUERY_ON_SERVER[0]() if _QUERY_ON_SERVER else "?"
        in_page = field_input(page, "Query").input_value()
        raise TimeoutError(f"{exc} (query on the server {on_server!r}, in the page {in_page!r})") from None
    drawn = time.perf_counter() - started
    page.wait_for_timeout(int(SETTLE_S * 1000))
    frames = wire.between(started, started + drawn + SETTLE_S)
    extra: dict[str, Any] = {}
    if gui is not None and unsubscribe is not None:
        unsubscribe()
        # When the server saw each step, from the click (where the 0.6 s goes: page -> server,
        # capture + detect, grasp planning, drawing, the page's own paint).
        extra["server_events_s"] = [(kind, round(t - started, 3)) for kind, t in timeline if t - started <= drawn]
        extra["draw_stats"] = gui.draw_stats()
    return extra | {
        "query": query,
        "click_to_drawn_s": round(drawn, 3),
        "bytes": sum(f.nbytes for f in frames),
        "frames": len(frames),
        "bytes_by_type": message_bytes(frames),
        "load": loadavg,
    }


def reset_scene(page: Any) -> None:
    """Reset the scene from the Scene folder. The clicks during a pick toggle that folder an unknown
    number of times, so it is opened only when its Reset button is hidden."""
    reset = page.get_by_role("button", name="Reset scene")
    if not reset.is_visible():
        page.get_by_text("Scene", exact=True).first.click()
        reset.wait_for(state="visible", timeout=10_000)
    reset.click()
    wait_status(page, "New scene", timeout_s=120)


def _p90_gap_ms(times: list[float]) -> float | None:
    gaps = sorted(b - a for a, b in pairwise(times))
    return round(gaps[int(0.9 * (len(gaps) - 1))], 1) if gaps else None


def choose(page: Any, label: str, option_text: str | re.Pattern[str]) -> None:
    field_input(page, label).click()
    page.get_by_role("option").filter(has_text=option_text).first.click()


def measure_execute(page: Any, wire: Wire, session: Session, gui: ConsoleGui | None = None) -> dict[str, Any]:
    from console.events import Busy, PickFinished, SessionEvent

    window: dict[str, float] = {}

    def on_event(event: SessionEvent) -> None:
        if isinstance(event, Busy) and event.command == "execute":
            window["start"] = time.perf_counter()
        elif isinstance(event, PickFinished):
            window["end"] = time.perf_counter()

    unsubscribe = session.subscribe(on_event)
    choose(page, "Grasp", re.compile(r"\bok\b"))  # the best valid grasp
    wait_status(page, "Press Execute")
    page.evaluate(PAGE_PROBE)
    loadavg = load()
    if gui is not None:
        gui.draw_stats(reset=True)
    cpu_before, cpu_started = cpu_seconds(), time.perf_counter()
    page.get_by_role("button", name="Execute", exact=True).click()
    folder = page.get_by_text("Scene", exact=True).first
    clicks = 0
    click_timeouts = 0
    deadline = time.monotonic() + 120
    while "pick " not in status_text(page).lower():
        if time.monotonic() > deadline:
            raise TimeoutError("the pick never finished")
        if "executing" in status_text(page).lower() or "stopping" in status_text(page).lower():
            try:
                folder.click(timeout=5_000, force=True)  # the panel reflows as the status changes
                clicks += 1
            except Exception:  # the page could not even take the click within 5 s
                click_timeouts += 1
        page.wait_for_timeout(150)
    cores_used = cpu_delta(cpu_before, cpu_seconds(), time.perf_counter() - cpu_started)
    outcome = status_text(page)
    page.wait_for_timeout(500)
    unsubscribe()
    probe = page.evaluate("() => window.__bench")
    frames_3d = page.evaluate("() => window.__frames3d || []")
    status = probe["status"]
    start_page = next((t for t, s in status if "executing" in s.lower()), None)
    end_page = next((t for t, s in status if "pick " in s.lower()), None)
    shown: list[float] = []
    drawn_3d: list[float] = []
    if start_page is not None and end_page is not None:
        shown = [t for t in probe["src"] if start_page <= t <= end_page]
        drawn_3d = [t for t in frames_3d if start_page <= t <= end_page]
    page_window_s = (end_page - start_page) / 1000.0 if start_page is not None and end_page is not None else None

    # Arm poses and camera images on the wire, by the server's clock, within the session's window.
    frames = wire.between(window.get("start", 0.0), window.get("end", 0.0))
    robot_updates: Counter[str] = Counter()
    image_updates = 0
    scene_images = 0
    for frame in frames:
        for m in frame.decode()[1]:
            kind, name = m.get("type"), str(m.get("name", ""))
            if kind in ("SetOrientationMessage", "SetPositionMessage") and name.startswith("/world/robot"):
                robot_updates[name + ":" + kind] += 1
            elif kind == "GuiUpdateMessage" and "_data" in (m.get("updates") or {}):
                image_updates += 1
            elif kind == "ImageMessage" or (kind == "SceneNodeUpdateMessage" and "_data" in (m.get("updates") or {})):
                scene_images += 1
    server_window_s = window.get("end", 0.0) - window.get("start", 0.0)
    poses = max(robot_updates.values(), default=0)
    answer_ms = [round(v, 1) for v in probe["clicks"]]
    return {
        "outcome": outcome,
        "load": loadavg,
        "load_after": load(),
        "page_window_s": None if page_window_s is None else round(page_window_s, 3),
        "camera_frames_shown": len(shown),
        "camera_frames_per_s": round(len(shown) / page_window_s, 2) if page_window_s else None,
        "frames_3d_drawn": len(drawn_3d),
        "frames_3d_per_s": round(len(drawn_3d) / page_window_s, 2) if page_window_s else None,
        "frame_3d_gap_ms_p90": _p90_gap_ms(drawn_3d),
        "server_window_s": round(server_window_s, 3),
        "arm_poses_sent": poses,
        "arm_poses_per_s": round(poses / server_window_s, 2) if server_window_s > 0 else None,
        # The page draws a pose only in a 3D frame: it shows at most the fewer of the two.
        "arm_poses_shown_per_s_at_most": (
            min(round(poses / server_window_s, 2), round(len(drawn_3d) / page_window_s, 2))
            if server_window_s > 0 and page_window_s else None
        ),
        "camera_images_sent": image_updates,
        "scene_images_sent": scene_images,
        "bytes_during_execute": sum(f.nbytes for f in frames),
        "bytes_per_s_during_execute": round(sum(f.nbytes for f in frames) / server_window_s) if server_window_s > 0 else None,
        "clicks_during_execute": clicks,
        "clicks_not_taken_within_5s": click_timeouts,
        "click_to_painted_ms": answer_ms,
        "click_to_painted_ms_median": round(statistics.median(answer_ms), 1) if answer_ms else None,
        "click_to_painted_ms_max": max(answer_ms) if answer_ms else None,
        "cores_used": cores_used,
        "event_timing_over_16ms": probe["events"],
        "draw_stats": gui.draw_stats() if gui is not None else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.console_view", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--detects", type=int, default=5, help="timed Detects after the first (default 5)")
    parser.add_argument("--executes", type=int, default=1, help="picks measured (default 1; each after a Reset)")
    parser.add_argument("--page-query", default="", help=(
        "a query string for the page's URL, e.g. fixedDpr=0.5 (viser's setting that draws the 3D view "
        "at that fraction of the screen's resolution)"))
    parser.add_argument("--label", default="", help="a name for this run in the JSON (e.g. baseline)")
    parser.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    if not CHROMIUM.exists():
        parser.error(f"{CHROMIUM} not found (Debian's chromium package)")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

    import viser
    from playwright.sync_api import sync_playwright

    from console.gui import serve
    from console.session import Session, SessionConfig

    report: dict[str, Any] = {"benchmark": "console_view", "label": args.label, "page_query": args.page_query, "load_start": load(),
                              "viser": viser.__version__, "python": platform.python_version()}
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        session = Session(SessionConfig(record_path=Path(tmp) / "bench.rrd"), cell=crafted_cell())
        server, gui = serve(session, host="127.0.0.1", port=0, verbose=False)
        query_box = getattr(getattr(gui, "query_panel", None), "query", None)
        if query_box is not None:
            _QUERY_ON_SERVER[:] = [lambda: str(query_box.value)]
        report["session_and_server_start_s"] = round(time.perf_counter() - started, 2)
        try:
            with sync_playwright() as p:
                browser = launch_chromium(p)
                report["chromium"] = browser.version
                page = browser.new_page(viewport={"width": 1500, "height": 950})
                page.add_init_script(FRAME_PROBE)
                wire = Wire()
                wire.attach(page)
                page.goto(f"http://127.0.0.1:{server.get_port()}/" + (f"?{args.page_query}" if args.page_query else ""))
                detect_button(page).wait_for(timeout=60_000)
                wait_status(page, "Ready")
                report["start_to_page_ready_s"] = round(time.perf_counter() - started, 2)
                report["bytes_initial_page"] = sum(f.nbytes for f in wire.frames)

                first = timed_detect(page, wire, "red cube", gui)
                report["first_detect"] = first
                report["first_detect_s"] = first["click_to_drawn_s"]
                detects = [timed_detect(page, wire, QUERIES[i % len(QUERIES)], gui) for i in range(args.detects)]
                report["detects"] = detects
                report["detect_click_to_drawn_s_median"] = round(statistics.median(d["click_to_drawn_s"] for d in detects), 3)
                report["bytes_per_detect_median"] = int(statistics.median(d["bytes"] for d in detects))
                report["detect_load"] = [d["load"] for d in detects]

                executes = []
                for index in range(args.executes):
                    if index:
                        reset_scene(page)
                    timed_detect(page, wire, "red cube")
                    executes.append(measure_execute(page, wire, session, gui))
                report["executes"] = executes
                for key in ("camera_frames_per_s", "arm_poses_per_s", "arm_poses_shown_per_s_at_most", "frames_3d_per_s",
                            "click_to_painted_ms_max"):
                    values = [e[key] for e in executes if e[key] is not None]
                    report[f"execute_{key}_median"] = statistics.median(values) if values else None
                browser.close()
        finally:
            gui.close()
            server.stop()
            session.close()
    report["load_end"] = load()
    write_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
