"""The operator's live map on localhost: a page of our own, drawn from the mission's layers.

``albatross mission --view``, ``albatross fleet up --view`` and ``albatross search --view``
serve it (:class:`LiveView`, stdlib HTTP on ``127.0.0.1`` only). The page is one HTML file
with its script inline, no asset from anywhere else: it needs no internet and no GPU. It
draws an SVG of the zone, coast, runway, the radar map as an image layer, the candidates
with their probability of being the target, relays and their links, each vehicle's truth
and estimated tracks, detections and the confirmed target, and beside it the mission's
phase and each fixed-wing's latest camera frame with its boxes. It fetches ``scene.json``
twice a second; the HTML carries the scene as it was when served, so a page drawn once
(a headless screenshot) shows data without waiting for a fetch.

Why a page of our own and not Rerun's web viewer (which the recordings are for,
:mod:`sitl.missions.recording`): that viewer is a WebGPU/WebGL2 wasm application, which a
headless browser without a GPU renders through a software rasteriser that is slow on a
shared CPU, and whose canvas is laid out by the viewer's own heuristics, so what it shows
cannot be checked where it matters (the vehicle layer at the vehicles' positions). The
page lays its map out by a fixed projection (:func:`project`), which the tests use to find
each vehicle's pixels in a screenshot.

The scene is plain JSON (:class:`LiveScene`), filled by whoever sees the mission: the
in-process harness (the world and its station: every layer), or an operator following a
station's ``StationStatus`` (:class:`StatusFollower`: the vehicles as the station hears
them, its phase and confirmation; no truth, no radar map, no camera frames).
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from albatross.jsonsafe import json_safe
from albatross.roles import Role
from albatross.scenario import Scenario
from groundstation.live_view_page import PAGE as _PAGE

__all__ = ["LiveScene", "LiveView", "StatusFollower", "static_layers", "project",
           "MAP_PX", "FIXED_WING_COLOURS"]

#: The map's square on the page, in CSS pixels, at the page's top-left corner.
MAP_PX = 720
#: Fixed-wing markers, in the order the vehicles are listed: saturated colours that neither
#: the grey radar map, the sand coast nor the other layers use, so a screenshot's pixels
#: of one tell its vehicle.
FIXED_WING_COLOURS = ["#e6007e", "#0077ff", "#ff8800", "#00b050", "#9b30ff"]
#: Track points kept per vehicle and layer (the page redraws them all twice a second).
MAX_TRACK = 4000


def static_layers(s: Scenario) -> dict[str, Any]:
    """What does not move in a mission: zone, its halves, coast, runway, anchors, base, and
    the map's view box (metres: x0, y0, x1, y1) that the page projects by."""
    z = s.zone
    coast = np.asarray(s.coast_polygon, float).reshape(-1, 2)
    rw = s.runway
    pad = 250.0
    x0 = min(z.x_min, float(coast[:, 0].min()) if len(coast) else z.x_min) - pad
    y0 = min(z.y_min, rw.y) - pad
    x1, y1 = z.x_max + pad, z.y_max + pad
    side = max(x1 - x0, y1 - y0)  # square, centred: the page's map is square
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return {
        "name": s.name,
        "zone": [z.x_min, z.x_max, z.y_min, z.y_max], "split_y": z.split_y,
        "coast": coast.round(1).tolist(),
        "runway": [rw.x, rw.y, rw.size_m],
        "anchors": [[a.x, a.y] for a in s.fleet.anchors],
        "base": list(s.fleet.base_station[:2]),
        "view": [cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2],
        "target_type": s.vessels.target_type,
    }


def project(view: Iterable[float], x: float, y: float, px: int = MAP_PX) -> tuple[float, float]:
    """Page pixel (column, row) of the point (x east, y north) [m] in the map's square: the
    very projection the page draws by (north up)."""
    x0, y0, x1, y1 = view
    k = px / (x1 - x0)
    return (x - x0) * k, (y1 - y) * k


class LiveScene:
    """The layers the page draws, safe to update from the mission's thread while the server
    reads them: ``static`` once, ``update(**layers)`` as the mission goes, the radar map
    and camera frames as encoded images (PNG, JPEG) with a revision the page asks for."""

    def __init__(self, static: dict[str, Any] | None = None) -> None:
        self._lock = threading.Lock()
        self._layers: dict[str, Any] = {"static": static or {}, "t": 0.0, "phase": "",
                                        "message": "", "confirmed": None, "vehicles": [],
                                        "relays": [], "links": [], "candidates": [],
                                        "detections": [], "radar": None, "frames": {},
                                        "series": {}, "ended": False}
        self._radar_png = b""
        self._frames: dict[str, bytes] = {}

    def set_static(self, static: dict[str, Any]) -> None:
        with self._lock:
            self._layers["static"] = static

    def update(self, **layers: Any) -> None:
        with self._lock:
            self._layers.update(layers)

    def set_radar(self, png: bytes, bounds: Iterable[float]) -> None:
        """The radar map as a PNG over ``bounds`` (x_min, x_max, y_min, y_max)."""
        with self._lock:
            rev = (self._layers["radar"] or {}).get("rev", 0) + 1
            self._radar_png = png
            self._layers["radar"] = {"bounds": [float(b) for b in bounds], "rev": rev}

    def set_frame(self, name: str, jpeg: bytes, t: float, boxes: list[dict]) -> None:
        """A fixed-wing's latest camera frame (JPEG) taken at ``t``, with its boxes."""
        with self._lock:
            frames = dict(self._layers["frames"])
            rev = frames.get(name, {}).get("rev", 0) + 1
            frames[name] = {"t": t, "rev": rev, "boxes": boxes}
            self._frames[name] = jpeg
            self._layers["frames"] = frames

    def json(self) -> bytes:
        """The layers as strict JSON (NaN and infinity as null), encoded outside the lock:
        the layers are replaced whole by :meth:`update` and the setters, never changed in
        place, so a copy of the top level is a consistent view."""
        with self._lock:
            layers = dict(self._layers)
        return json.dumps(json_safe(layers), allow_nan=False, default=_finite).encode()

    def snapshot(self) -> dict[str, Any]:
        return json.loads(self.json())

    def radar_png(self) -> bytes:
        with self._lock:
            return self._radar_png

    def frame(self, name: str) -> bytes | None:
        with self._lock:
            return self._frames.get(name)


def _finite(v: Any) -> Any:
    """``json.dumps``'s hook for what JSON cannot hold: a numpy scalar as its Python value
    (null where not finite); anything else is an error."""
    if isinstance(v, np.generic):
        v = v.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    raise TypeError(f"not JSON: {type(v).__name__}")


class LiveView:
    """Serves ``scene`` on ``http://host:port/`` (port 0: a free one) from a daemon thread.

    Only ``127.0.0.1`` by default: the page is the operator's, on the operator's machine.
    """

    def __init__(self, scene: LiveScene, host: str = "127.0.0.1", port: int = 0) -> None:
        self.scene = scene
        handler = _handler(scene)
        self._server = ThreadingHTTPServer((host, port), handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, name="live-view",
                                        daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}/"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()


def _handler(scene: LiveScene) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *_: Any) -> None:  # the operator's console is the mission's
            pass

        def _send(self, body: bytes, ctype: str, code: int = 200) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def do_GET(self) -> None:  # noqa: N802 - the stdlib's name
            path = self.path.split("?", 1)[0]
            if path in ("/", "/index.html"):
                page = _PAGE.replace("__SCENE__", scene.json().decode())
                page = page.replace("__MAP_PX__", str(MAP_PX))
                page = page.replace("__COLOURS__", json.dumps(FIXED_WING_COLOURS))
                self._send(page.encode(), "text/html; charset=utf-8")
            elif path == "/scene.json":
                self._send(scene.json(), "application/json")
            elif path == "/radar.png" and scene.radar_png():
                self._send(scene.radar_png(), "image/png")
            elif path.startswith("/frame/") and path.endswith(".jpg"):
                jpg = scene.frame(path[len("/frame/"):-len(".jpg")])
                if jpg is None:
                    self._send(b"no frame", "text/plain", 404)
                else:
                    self._send(jpg, "image/jpeg")
            else:
                self._send(b"not found", "text/plain", 404)

    return Handler


class StatusFollower:
    """A scene from the ground station's ``StationStatus`` alone (``albatross search
    --view``, ``albatross fleet up --view``): each vehicle where the station last heard it
    (its own estimate, the only position the station has), the estimated tracks so built,
    the phase and the confirmed target. The station's status carries no radar map, no
    candidates and no camera frame, and an operator sees no truth."""

    def __init__(self, scene: LiveScene) -> None:
        self.scene = scene
        self._tracks: dict[str, list[list[float]]] = {}

    def on_status(self, st: Any) -> None:
        vehicles, relays = [], []
        for v in st.vehicles:
            tr = self._tracks.setdefault(v.name, [])
            if not tr or tr[-1][:2] != [round(v.x, 1), round(v.y, 1)]:
                tr.append([round(v.x, 1), round(v.y, 1)])
                del tr[:-MAX_TRACK]
            if v.role == Role.FIXED_WING:
                vehicles.append({"name": v.name, "truth": [], "est": list(tr), "lost": v.lost})
            elif v.role == Role.RELAY:
                relays.append({"name": v.name, "x": v.x, "y": v.y})
        conf = ({"x": st.target_x, "y": st.target_y, "t": st.confirmed_t}
                if st.confirmed else None)
        self.scene.update(t=float(st.t), phase=str(st.phase), message=st.message,
                          confirmed=conf, vehicles=vehicles, relays=relays,
                          series={"detections": st.detections,
                                  "target_detections": st.target_hits})
