"""``--operator web``: the operator console, a web page on which a person labels images and follows the mission.

Theory of operation
-------------------
:class:`WebOperator` has the same non-blocking interface as every backend
(``ask(request, now)``, ``poll(now)``, ``name``, and the optional
``observe(message, now)``; see :mod:`topside.operators`) plus a lifecycle:
``setup()`` restores what the station's data folder holds (labels, images,
track: :class:`~topside.mission_view.MissionView`) and starts a
:class:`~topside.http_server.BoundedHTTPServer` (one thread, bounded
connections and timeouts: a slow client costs only itself) in a daemon thread
(``ask``/``poll`` call it on first use), ``close()`` stops it. The station's
loop never waits on the HTTP thread: ``ask``, ``poll`` and ``observe`` only
take a lock around in-memory state.

The page is package data, ``topside/static/`` (``index.html``, ``console.css``,
``console.js``: plain files, no build step, nothing fetched from elsewhere),
read with :mod:`importlib.resources`. It polls ``/api/state`` every second.

Undo is honest: a label posted to ``/api/label`` is *held* here for
``undo_grace_s`` wall seconds (default 5; a person's seconds, whatever
``--time-scale`` is) and ``poll`` hands it to the station only after that, so
until then ``/api/undo`` puts the image back among the questions and nothing
has been stored or sent. A label still held when the station stops is not
sent: the image is asked again after the restart.

Time base: every ``*_s`` in the API is the station's mission time (the ``now``
it passes to ``ask``/``poll``/``observe``; the HTTP thread uses the last
``poll``'s). ``*_utc`` strings are wall-clock UTC, for people only.

Login (as Jupyter does): each start draws a random token
(:func:`secrets.token_urlsafe`; or the caller gives one, e.g. read from a
file) and logs, at WARNING so it reaches the console, the link
``open http://127.0.0.1:PORT/?token=...``. Visiting ``/?token=<token>`` sets an
HttpOnly, SameSite=Strict cookie (named after the port, so two stations on
one host do not log each other out) and redirects to ``/``. Every other
request needs that cookie or ``Authorization: Bearer <token>``.

Checks, in this order, on every request (each failure a JSON ``{"error": ...}``)::

    Host header     one of the names this server answers to: 127.0.0.1, localhost, [::1],
                    the configured host (and, bound to 0.0.0.0/::, this machine's names or any
                    IP literal), with the bound port                                -> 421
                    (DNS rebinding: a page on evil.example resolving to 127.0.0.1 sends
                    Host: evil.example)
    credentials     the login cookie or a Bearer token, compared in constant time   -> 401
    POST only:      Origin, if sent, equal to http://<Host>; "null" is refused      -> 403
                    Content-Type application/json (a cross-site <form> can send only
                    text/plain, urlencoded or multipart, never JSON without CORS)   -> 415

Every response forbids framing and carries a Content-Security-Policy allowing
only this server's own scripts, styles and images.

HTTP interface (bound to 127.0.0.1 by default; port 0 picks a free port, logged)::

    GET  /?token=<token>    log in: sets the cookie, 303 to /
    GET  /                  the console (topside/static/index.html)
    GET  /static/<file>     its CSS and JavaScript
    GET  /images/<id>.jpg   the thumbnail, from ``<data>/images/<id>.jpg`` (the station's store),
                            or the request's own bytes if the file is missing
    GET  /api/state         {"operator", "brief", "undo_grace_s", "now_s", "utc", "pending": [request...,
                            newest first, each with "why" in words], "held": [label within its grace...],
                            "recent": [label..., newest first], "waiting": {image_id, since_s, age_s, count} | null,
                            "counts": {waiting, held, vehicle_open, vehicle_open_at_s} (see waiting_counts),
                            "mission": {state, step, ...} | null, "ended", "link": {..., "trust": the
                            station's Edge.trust(): {state, run, refused: {reason: n}, line, ...} | null}, "area",
                            "track": [[north_m, east_m]...], "images": [{image_id, north_m, east_m, status}...]}
    POST /api/label         {"image_id": int, "interesting": bool} -> 200 {"ok": true, "send_in_s": ...}
    POST /api/undo          {"image_id": int} -> 200 {"ok": true}: the held label is dropped, the image
                            waits again; 409 once it has gone to the station
    POST /api/detail        {"image_id": int} -> 200 {"ok": true, "layer": n}: "more detail" -- the station
                            asks the vehicle for refinement layer n of the image (detail_wanted); 409 when
                            the image has all its layers or layer n is already asked for

Each pending/held request also says what the image has cost and what more would cost:
``bytes`` received of it (thumbnail + refinement layers, from the data folder, so it
survives a restart), ``layers``, ``more_bytes`` (the station's refinement budget) and
``more_airtime_s`` (those bytes at the link's uplink bit rate, once the relay's stats
have said what it is, else null; payload only, framing and retries add to it).
                            400 bad JSON / wrong types / unknown keys, 404 unknown image id,
                            409 already answered (or the mission ended), 413 body too large; always a
                            JSON ``{"error": "..."}`` naming the problem.

Invariants
----------
* Nothing is served, and no label accepted, without the token; no state
  changes on a GET.
* Each asked image is answered at most once: the first POST wins, later ones get 409
  (an undo within the grace makes it unanswered again).
* An answer leaves ``poll`` exactly once, and never before its grace has passed.
  After that, the image is forgotten as "answered" only if it is asked again
  (a station restart re-asks stored, unlabelled requests), and then it is pending again.
* No request can kill the server: every handler error becomes a JSON 500 and a log line.
"""

from __future__ import annotations

import hmac
import http.cookies
import http.server
import importlib.resources
import ipaddress
import json
import logging
import math
import re
import secrets
import socket
import threading
import time
import urllib.parse
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from corobot.shared.errors import ConfigError, MapError
from corobot.shared.messages import LabelRequest
from corobot.topside.http_server import BoundedHTTPServer, ServerLimits
from corobot.topside.mission_view import MissionView, explain_why

__all__ = ["WebOperator", "STATIC_FILES", "DEFAULT_UNDO_GRACE_S", "read_token_file", "survey_area_of_world"]

log = logging.getLogger(__name__)

#: Largest POST body accepted, bytes (a label is ~40 bytes of JSON).
MAX_BODY_BYTES = 16 * 1024
#: How many labels the page lists (newest first).
RECENT_LABELS = 50
#: Wall seconds a posted label waits, undoable, before the station gets it.
DEFAULT_UNDO_GRACE_S = 5.0
#: Longest accepted grace and brief.
MAX_UNDO_GRACE_S = 600.0
MAX_BRIEF_CHARS = 300

#: The page's files (topside/static/) and their content types; nothing else under /static/ is served.
STATIC_FILES = {
    "index.html": "text/html; charset=utf-8",
    "console.css": "text/css; charset=utf-8",
    "console.js": "text/javascript; charset=utf-8",
    "favicon.svg": "image/svg+xml",
}
_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
    "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)

_IMAGE_PATH = re.compile(r"^/images/(\d{1,19})\.jpg$")
_STATIC_PATH = re.compile(r"^/static/([a-z]+\.(?:html|css|js|svg))$")


def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _static(name: str) -> bytes:
    return importlib.resources.files("corobot.topside").joinpath("static", name).read_bytes()


def survey_area_of_world(path: str | Path | None) -> dict[str, float] | None:
    """The survey area of a world file (its grid and ``cell_size_m``; origin 0, 0), or None if there is no
    usable world file (the map then fits what the vehicle reports).

    Only the geometry is used, never what is interesting where: the console must not show the answers.
    """
    if not path:
        return None
    from corobot.shared.world_file import read_world

    try:
        arrays = read_world(path)
    except MapError as exc:
        log.warning("the console's map ignores the world file: %s", exc)
        return None
    nx, ny = arrays.shape
    return {"nx": nx, "ny": ny, "cell_size_m": arrays.cell_size_m, "origin_north_m": 0.0, "origin_east_m": 0.0}


@dataclass
class _Pending:
    request: LabelRequest
    asked_s: float  # mission time of the ask
    received_s: float  # mission time the station first received it (the age the page shows)
    seq: int  # ask order, to break ties between equal stamps


@dataclass
class _Held:
    pending: _Pending
    interesting: bool
    answered_s: float  # mission time (the last poll's)
    answered_utc: str
    release_at: float  # wall clock (``wall_clock()``) at which poll hands it on


class _HTTPError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def _verdict(interesting: bool) -> str:
    return "interesting" if interesting else "not interesting"


def _check_brief(brief: str) -> str:
    text = " ".join(str(brief).split())
    if len(text) > MAX_BRIEF_CHARS or not text.isprintable():
        raise ConfigError(
            "brief", f"must be one printable line of at most {MAX_BRIEF_CHARS} characters, got {len(text)} characters"
        )
    return text


class WebOperator:
    """A person answering on the console served at ``http://host:port/``.

    ``images_dir`` is the station's ``<data>/images`` (thumbnails are served
    from there); ``data_dir`` (default its parent) the folder whose records are
    restored at setup. ``brief`` says what counts as interesting; ``undo_grace_s``
    how long (wall seconds of ``wall_clock``) a label can be undone before the
    station gets it; ``area`` the survey area for the map (see
    :class:`~topside.mission_view.MissionView`). ``port=0`` binds a free port;
    :attr:`url` tells which, once :meth:`setup` has run.
    """

    def __init__(
        self,
        images_dir: Path | str,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        name: str = "web",
        token: str | None = None,
        token_file: Path | str | None = None,
        data_dir: Path | str | None = None,
        brief: str = "",
        undo_grace_s: float = DEFAULT_UNDO_GRACE_S,
        area: dict[str, float] | None = None,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.images_dir = Path(images_dir)
        self.data_dir = Path(data_dir) if data_dir is not None else self.images_dir.parent
        self.host = host
        self.port = int(port)
        self.name = name
        self.brief = _check_brief(brief)
        if not (
            isinstance(undo_grace_s, (int, float))
            and math.isfinite(undo_grace_s)
            and 0 <= undo_grace_s <= MAX_UNDO_GRACE_S
        ):
            raise ConfigError("undo_grace_s", f"must be 0 to {MAX_UNDO_GRACE_S:g} seconds, got {undo_grace_s!r}")
        self.undo_grace_s = float(undo_grace_s)
        self.wall_clock = wall_clock
        if token is None and token_file is not None:
            token = read_token_file(token_file)
        if token is not None and not _valid_token(token):
            raise ConfigError("web_token", "the web token must be 16 to 256 characters from A-Z a-z 0-9 . _ ~ + / = -")
        #: The login secret: given, or fresh for every start of the station.
        self.token = token if token is not None else secrets.token_urlsafe(32)
        self._lock = threading.Lock()
        self._pending: dict[int, _Pending] = {}
        self._held: dict[int, _Held] = {}  # answered, undoable, not yet polled
        self.view = MissionView(area=area)
        self._now = 0.0  # the newest mission time the station gave
        self._seq = 0
        self._server: BoundedHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self._restored = False
        # who used the console: the rehearsal's summary says whether a person was there (console-visits.json)
        self.visits: dict[str, Any] = {
            "logins": 0,
            "first_login_utc": None,
            "last_login_utc": None,
            "state_requests": 0,
            "labels_given": 0,
        }
        self.refinement_bytes = 1000  # what one "more detail" asks for (the station config's refinement_bytes)
        self.link_preset: str | None = None  # the relay's preset and uplink bit rate, from its link stats
        self.link_up_bps: float | None = None
        # the station's Edge.trust() (shared/secure_port.py), replaced whole on each loop: run, handshake, refusals
        self.link_trust: dict[str, Any] | None = None
        self._detail_asked: dict[int, int] = {}  # image id -> layer asked for, until it arrives
        self._detail_wanted: list[int] = []

    # -- lifecycle -------------------------------------------------------

    def setup(self) -> str:
        """Restore the data folder's history, start the HTTP server (idempotent); returns its URL.

        ConfigError (``web_port``) if it cannot bind.
        """
        if self._server is not None:
            return self.url
        if self._closed:
            raise RuntimeError("WebOperator was closed")
        self._restore()
        try:
            server = BoundedHTTPServer((self.host, self.port), _Handler, ServerLimits(max_body_bytes=MAX_BODY_BYTES))
        except OSError as exc:
            raise ConfigError(
                "web_port",
                f"cannot serve the labelling page on {self.host}:{self.port} "
                f"({exc.strerror or exc}); choose another --web-port, or 0 for a "
                f"free one",
            ) from None
        server.operator = self  # type: ignore[attr-defined]
        self._server = server
        self.port = server.server_address[1]
        self._thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.05}, name="web-operator", daemon=True
        )
        self._thread.start()
        # WARNING, so the link reaches the console at the default log level (as Jupyter prints its own);
        # console only: the token never goes into a log file (shared/logs.py)
        log.info("web operator: serving the console on %s (the login link went to the console)", self.url)
        log.warning("web operator: to label images, open %s", self.login_url, extra={"console_only": True})
        return self.url

    def _restore(self) -> None:
        """The labels, images, acks and track already in the station's data folder (a restarted station)."""
        if self._restored:
            return
        self._restored = True
        from corobot.topside.store import Store, read_telemetry

        try:  # a restarted station counts on from its record of visitors
            earlier = json.loads((self.data_dir / "console-visits.json").read_text())
            if isinstance(earlier, dict):
                self.visits.update(
                    {
                        k: v
                        for k, v in earlier.items()
                        if k in self.visits
                        and isinstance(v, type(self.visits[k]) if self.visits[k] is not None else str)
                    }
                )
        except (OSError, ValueError):
            pass

        try:
            loaded = Store(self.data_dir).load()  # read-only
            telemetry = read_telemetry(self.data_dir)
        except OSError as exc:
            log.warning("web operator: cannot read the history in %s (%s); the page starts empty", self.data_dir, exc)
            return
        with self._lock:
            self.view.restore(loaded.requests, loaded.labels, loaded.acks, telemetry)
            if self.view.labels:
                log.info(
                    "web operator: restored %d labels, %d images and %d track points from %s",
                    len(self.view.labels),
                    len(self.view.images),
                    len(self.view.track),
                    self.data_dir,
                )

    @property
    def login_url(self) -> str:
        """The page's URL with the token: opening it logs the browser in."""
        return f"{self.url}?token={urllib.parse.quote(self.token, safe='')}"

    @property
    def cookie_name(self) -> str:
        # cookies are not scoped by port: one name per port keeps two stations on one host apart
        return f"corobot_web_{self.port}"

    def allowed_hosts(self) -> set[str]:
        """Host names (no port) this server answers to; see :meth:`host_allowed`."""
        names = {"127.0.0.1", "localhost", "[::1]", "::1"}
        h = self.host.strip().lower()
        names.add(h)
        names.add(f"[{h}]" if ":" in h and not h.startswith("[") else h)
        if h in ("0.0.0.0", "::", ""):
            for fn in (socket.gethostname, socket.getfqdn):
                try:
                    names.add(fn().lower())
                except OSError:
                    pass
        return names

    def host_allowed(self, host_header: str | None) -> bool:
        """Is ``Host: host_header`` one of ours (name and port)? The DNS-rebinding check."""
        if not host_header:
            return False
        value = host_header.strip().lower()
        m = re.fullmatch(r"(\[[0-9a-f:.]+\]|[^:\[\]]+)(?::(\d{1,5}))?", value)
        if m is None:
            return False
        name, port = m.group(1), int(m.group(2)) if m.group(2) else 80
        if port != self.port:
            return False
        if name in self.allowed_hosts():
            return True
        if self.host.strip() in ("0.0.0.0", "::", ""):
            # bound to every interface: any IP literal is fine (rebinding needs a DNS name)
            try:
                ipaddress.ip_address(name.strip("[]"))
                return True
            except ValueError:
                return False
        return False

    def token_ok(self, candidate: str | None) -> bool:
        return candidate is not None and hmac.compare_digest(
            candidate.encode("utf-8", "replace"), self.token.encode("utf-8")
        )

    @property
    def url(self) -> str:
        host = self.host if ":" not in self.host else f"[{self.host}]"
        if host in ("0.0.0.0", "[::]", ""):
            host = "127.0.0.1"
        return f"http://{host}:{self.port}/"

    def note_login(self) -> None:
        """A browser logged in (the token link was opened): counted, and written at once."""
        with self._lock:
            utc = _utc_now()
            self.visits["logins"] += 1
            self.visits["first_login_utc"] = self.visits["first_login_utc"] or utc
            self.visits["last_login_utc"] = utc
        self.write_visits()

    def write_visits(self) -> None:
        """``<data>/console-visits.json``: logins, page updates served and labels given (a small file,
        rewritten whole; a failure to write only costs the summary's verdict)."""
        with self._lock:
            text = json.dumps(self.visits, indent=1) + "\n"
        try:
            self.data_dir.mkdir(parents=True, exist_ok=True)
            tmp = self.data_dir / "console-visits.json.tmp"
            tmp.write_text(text)
            tmp.replace(self.data_dir / "console-visits.json")
        except OSError as exc:
            log.warning("web operator: cannot write %s (%s)", self.data_dir / "console-visits.json", exc)

    def close(self) -> None:
        """Stop the server and its thread (idempotent). Labels still held (within their grace) are not sent."""
        if not self._closed and self._server is not None:
            self.write_visits()
        self._closed = True
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
            server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def __enter__(self) -> WebOperator:
        self.setup()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the operator interface (station thread) -------------------------

    def ask(self, request: LabelRequest, now: float) -> None:
        self.setup()
        with self._lock:
            self._now = max(self._now, float(now))
            iid = request.image_id
            if iid in self._pending or iid in self._held:
                return
            # asked again after its answer left poll(): the station did not keep it (restart); ask anew
            self.view.labels.pop(iid, None)
            self.view.add_image(request, now)
            received = self.view.images[iid].get("received_s")
            self._seq += 1
            self._pending[iid] = _Pending(
                request, float(now), float(received if received is not None else now), self._seq
            )

    def poll(self, now: float) -> list[tuple[int, bool]]:
        """Labels whose undo grace has passed, in the order they were given; each exactly once."""
        self.setup()
        wall = self.wall_clock()
        out = []
        with self._lock:
            self._now = max(self._now, float(now))
            for iid in [i for i, h in self._held.items() if h.release_at <= wall]:
                held = self._held.pop(iid)
                out.append((iid, held.interesting))
                self.view.label_sent(iid, held.interesting, now, utc=held.answered_utc)
        return out

    def observe(self, message: object, now: float) -> None:
        """What the station heard from the vehicle (Telemetry, MissionStatus, Heartbeat, Ack, LabelRequest,
        Refinement: applied, so its "more detail" is no longer outstanding)."""
        from corobot.shared.messages import Refinement

        with self._lock:
            self._now = max(self._now, float(now))
            if isinstance(message, Refinement):
                if self._detail_asked.get(message.image_id, 0) <= message.layer:
                    self._detail_asked.pop(message.image_id, None)
                return
            self.view.observe(message, now)

    def detail_wanted(self) -> list[int]:
        """Images the person asked "more detail" of since the last call (the station sends the requests)."""
        with self._lock:
            out, self._detail_wanted = self._detail_wanted, []
        return out

    def _layers(self, image_id: int) -> tuple[int, int]:
        """(bytes received of the image, refinement layers) from the data folder (so they survive a restart)."""
        total, layers = 0, 0
        try:
            total = (self.images_dir / f"{image_id}.jpg").stat().st_size
            while True:
                total += (self.images_dir / f"{image_id}.layer{layers + 1}.bin").stat().st_size
                layers += 1
        except OSError:
            pass
        return total, layers

    def _cost_json(self, image_id: int) -> dict[str, Any]:
        from corobot.shared.imagelayers import MAX_LAYERS

        total, layers = self._layers(image_id)
        more = self.refinement_bytes if layers < MAX_LAYERS else 0
        airtime = more * 8.0 / self.link_up_bps if self.link_up_bps and more else None
        return {
            "bytes": total,
            "layers": layers,
            "more_bytes": more,
            "more_airtime_s": airtime,
            "link_preset": self.link_preset,
            "detail_asked": image_id in self._detail_asked,
            # a refined view is a new URL, so the browser fetches it (the path alone stays /images/<id>.jpg)
            "image_url": f"/images/{image_id}.jpg" + (f"?v={layers}" if layers else ""),
        }

    def more_detail(self, image_id: int) -> dict[str, Any]:
        """The page's "more detail": queue a DetailRequest for the image's next layer (see the module docstring)."""
        from corobot.shared.imagelayers import MAX_LAYERS

        with self._lock:
            known = image_id in self._pending or image_id in self._held or image_id in self.view.images
            if not known:
                raise _HTTPError(404, f"no image {image_id}")
            _, layers = self._layers(image_id)
            if layers >= MAX_LAYERS:
                raise _HTTPError(409, f"image {image_id} already has all {MAX_LAYERS} refinement layers")
            if self._detail_asked.get(image_id) == layers + 1:
                raise _HTTPError(409, f"more detail of image {image_id} is already asked for (layer {layers + 1})")
            self._detail_asked[image_id] = layers + 1
            self._detail_wanted.append(image_id)
        log.info("web operator: more detail of image %d asked (layer %d)", image_id, layers + 1)
        return {"ok": True, "image_id": image_id, "layer": layers + 1}

    # -- HTTP side (server threads) --------------------------------------

    def state_json(self, *, count_visit: bool = False) -> dict[str, Any]:
        """Everything the page shows; see the module docstring. ``count_visit``: a page's poll (counted in
        :attr:`visits`, so the rehearsal's summary knows a person was looking)."""
        wall = self.wall_clock()
        with self._lock:
            if count_visit:
                self.visits["state_requests"] += 1
            now = self._now
            snap = self.view.snapshot(now)
            items = sorted(self._pending.values(), key=lambda p: (p.request.stamp_s, p.seq), reverse=True)
            pending = [{**_request_json(p, now), **self._cost_json(p.request.image_id)} for p in items]
            held = [
                {
                    **_request_json(h.pending, now),
                    **self._cost_json(h.pending.request.image_id),
                    "interesting": h.interesting,
                    "answered_s": h.answered_s,
                    "answered_utc": h.answered_utc,
                    "send_in_s": max(0.0, h.release_at - wall),
                }
                for h in self._held.values()
            ]
            recent = self._recent_json()
            for img in snap["images"]:
                iid = img["image_id"]
                img["status"] = (
                    "held"
                    if iid in self._held
                    else "waiting"
                    if iid in self._pending
                    else "unlabelled"
                    if img["interesting"] is None
                    else "interesting"
                    if img["interesting"]
                    else "not interesting"
                )
        snap["link"]["trust"] = self.link_trust
        counts = waiting_counts(pending, held, snap["mission"])
        waiting = None
        if pending and not snap["ended"]:
            oldest = min(pending, key=lambda p: p["received_s"])
            waiting = {
                "image_id": oldest["image_id"],
                "since_s": oldest["received_s"],
                "age_s": oldest["age_s"],
                "count": counts["waiting"],
            }
        return {
            "operator": self.name,
            "brief": self.brief,
            "undo_grace_s": self.undo_grace_s,
            "now_s": now,
            "utc": _utc_now(),
            "pending": pending,
            "held": held,
            "recent": recent,
            "waiting": waiting,
            "counts": counts,
            **snap,
        }

    def _recent_json(self) -> list[dict[str, Any]]:
        """Labels given, newest first: held ones (undoable), then those handed to the station (caller holds the
        lock)."""
        out = []
        for h in reversed(list(self._held.values())):
            out.append(
                self._label_json(h.pending.request.image_id, h.interesting, h.answered_s, h.answered_utc, "held")
            )
        sent = sorted(self.view.labels.values(), key=lambda r: r["seq"], reverse=True)
        for rec in sent[: max(0, RECENT_LABELS - len(out))]:
            out.append(
                self._label_json(
                    rec["image_id"],
                    rec["interesting"],
                    rec["sent_s"],
                    rec["sent_utc"],
                    "sent" if rec["acked_s"] is None else "acked",
                    acked_s=rec["acked_s"],
                )
            )
        return out

    def _label_json(
        self, iid: int, interesting: bool, at_s: float | None, utc: str, status: str, acked_s: float | None = None
    ) -> dict[str, Any]:
        img = self.view.images.get(iid, {})
        return {
            "image_id": iid,
            "interesting": interesting,
            "at_s": at_s,
            "utc": utc,
            "status": status,
            "acked_s": acked_s,
            "cell_ix": img.get("cell_ix"),
            "cell_iy": img.get("cell_iy"),
            "selector": img.get("selector"),
            "image_url": f"/images/{iid}.jpg",
        }

    def answer(self, image_id: int, interesting: bool) -> dict[str, Any]:
        """A label from the page: held for ``undo_grace_s``, then ``poll`` hands it to the station."""
        with self._lock:
            held, sent = self._held.get(image_id), self.view.labels.get(image_id)
            if held is not None:
                raise _HTTPError(
                    409,
                    f"image {image_id} was already labelled {_verdict(held.interesting)} at "
                    f"t = {held.answered_s:.0f} s (mission time); undo it first to change it",
                )
            if sent is not None:
                when = f" at t = {sent['sent_s']:.0f} s (mission time)" if sent["sent_s"] is not None else ""
                raise _HTTPError(409, f"image {image_id} was already labelled {_verdict(sent['interesting'])}{when}")
            if image_id not in self._pending:
                waiting = ", ".join(str(i) for i in sorted(self._pending)) or "none"
                raise _HTTPError(404, f"no label request for image {image_id} (waiting: {waiting})")
            if self.view.ended:
                state = (self.view.mission or {}).get("state")  # ended: a mission was heard, with this state
                raise _HTTPError(409, f"the mission has ended ({state}): the vehicle takes no more labels")
            p = self._pending.pop(image_id)
            utc = _utc_now()
            self._held[image_id] = _Held(p, interesting, self._now, utc, self.wall_clock() + self.undo_grace_s)
            self.visits["labels_given"] += 1
        log.info(
            "web operator: image %d labelled %s (sent in %g s unless undone)",
            image_id,
            _verdict(interesting),
            self.undo_grace_s,
        )
        return {"ok": True, "image_id": image_id, "interesting": interesting, "send_in_s": self.undo_grace_s}

    def undo(self, image_id: int) -> dict[str, Any]:
        """Take back a held label: the image waits for a label again. 409 once it has gone to the station."""
        with self._lock:
            held = self._held.pop(image_id, None)
            if held is None:
                sent = self.view.labels.get(image_id)
                if sent is not None:
                    when = f" at t = {sent['sent_s']:.0f} s (mission time)" if sent["sent_s"] is not None else ""
                    raise _HTTPError(
                        409,
                        f"too late to undo image {image_id}: its label went to the vehicle{when}; "
                        f"undo works for {self.undo_grace_s:g} s after labelling",
                    )
                if image_id in self._pending:
                    raise _HTTPError(409, f"image {image_id} has no label to undo")
                raise _HTTPError(404, f"no label for image {image_id} to undo")
            self._pending[image_id] = held.pending
        log.info("web operator: label of image %d undone; it waits again", image_id)
        return {"ok": True, "image_id": image_id}

    def image_bytes(self, image_id: int) -> bytes | None:
        """The refined view (``<id>.view.png``) if refinements arrived, else the thumbnail as received."""
        for path in (self.images_dir / f"{image_id}.view.png", self.images_dir / f"{image_id}.jpg"):
            try:
                return path.read_bytes()
            except OSError:
                pass
        with self._lock:
            p = self._pending.get(image_id) or (self._held[image_id].pending if image_id in self._held else None)
            return p.request.jpeg if p is not None else None


_TOKEN = re.compile(r"^[A-Za-z0-9._~+/=-]{16,256}$")
_TOKEN_IN_URL = re.compile(r"([?&]token=)[^&\s\"]*")


def _valid_token(token: str) -> bool:
    return isinstance(token, str) and _TOKEN.match(token) is not None


def read_token_file(path: Path | str) -> str:
    """The token in ``path`` (first line, whitespace stripped); ConfigError (``web_token_file``) if unusable."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("web_token_file", f"cannot read the web token from {path} ({exc})") from None
    lines = text.strip().splitlines()
    token = lines[0].strip() if lines else ""
    if not _valid_token(token):
        raise ConfigError(
            "web_token_file",
            f"{path} must hold one token of 16 to 256 characters from "
            f"A-Z a-z 0-9 . _ ~ + / = - (e.g. python3 -c 'import secrets; "
            f"print(secrets.token_urlsafe(32))')",
        )
    return token


def waiting_counts(pending: list, held: list, mission: dict[str, Any] | None) -> dict[str, Any]:
    """The one source of every "waiting" number the page shows (banner, list, header, mission panel).

    ``waiting``: images at this station with no label yet (the cards with buttons); ``held``: labelled,
    still undoable, not yet sent. ``vehicle_open``: the vehicle's own count of its requests without a
    label, as of its last telemetry (heard at ``vehicle_open_at_s``, station time) -- another quantity, which
    also counts requests still on the link or lost, so the page names it apart and never as "waiting".
    """
    vehicle_open = mission.get("queries_pending") if mission else None
    return {
        "waiting": len(pending),
        "held": len(held),
        "vehicle_open": vehicle_open if isinstance(vehicle_open, int) else None,
        "vehicle_open_at_s": mission.get("telemetry_heard_s") if mission and isinstance(vehicle_open, int) else None,
    }


def _request_json(p: _Pending, now: float) -> dict[str, Any]:
    r = p.request
    return {
        "image_id": r.image_id,
        "image_url": f"/images/{r.image_id}.jpg",
        "stamp_s": r.stamp_s,
        "asked_s": p.asked_s,
        "received_s": p.received_s,
        "age_s": max(0.0, now - p.received_s),
        "north_m": r.north_m,
        "east_m": r.east_m,
        "cell_ix": r.cell_ix,
        "cell_iy": r.cell_iy,
        "selector": r.selector,
        "utility": r.utility,
        "rank_of": r.rank_of,
        "why": explain_why(r.selector, r.utility, r.rank_of),
    }


def _json_object(body: bytes, fields: dict[str, tuple[Callable[[Any], bool], str]], example: str) -> list[Any]:
    """The values of ``fields`` (name -> (check, what it must be)) in a JSON object body; _HTTPError(400) if not."""
    try:
        data = json.loads(body.decode("utf-8"))
    except RecursionError:  # "[[[[...": 16 KiB of nesting is deeper than the parser's recursion limit
        raise _HTTPError(400, f"body is not JSON (nested too deeply); send {example}") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise _HTTPError(400, f"body is not JSON ({exc}); send {example}") from None
    if not isinstance(data, dict):
        raise _HTTPError(400, f"body must be a JSON object {example}, got {type(data).__name__}")
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise _HTTPError(400, f"unknown field(s) {', '.join(unknown)}; expected {' and '.join(fields)}")
    for key in fields:
        if key not in data:
            raise _HTTPError(400, f"missing field {key}")
    for key, (ok, what) in fields.items():
        if not ok(data[key]):
            raise _HTTPError(400, f"{key} must be {what}, got {json.dumps(data[key])}")
    return [data[k] for k in fields]


def _is_image_id(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


_IMAGE_ID = (_is_image_id, "a non-negative integer")


def parse_label_body(body: bytes) -> tuple[int, bool]:
    """``{"image_id": int, "interesting": bool}`` -> ``(image_id, interesting)``; _HTTPError(400) saying what is
    wrong."""
    image_id, interesting = _json_object(
        body,
        {"image_id": _IMAGE_ID, "interesting": (lambda x: isinstance(x, bool), "true or false")},
        '{"image_id": <int>, "interesting": <bool>}',
    )
    return image_id, interesting


def _image_type(data: bytes) -> str:
    """The content type of a thumbnail or refined view, from its magic numbers."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp"
    return "image/jpeg"


def parse_undo_body(body: bytes) -> int:
    """``{"image_id": int}`` -> ``image_id``; _HTTPError(400) saying what is wrong."""
    return _json_object(body, {"image_id": _IMAGE_ID}, '{"image_id": <int>}')[0]


class _Handler(http.server.BaseHTTPRequestHandler):
    server_version = "corobot-topside"
    protocol_version = "HTTP/1.1"

    @property
    def operator(self) -> WebOperator:
        return self.server.operator  # type: ignore[attr-defined]

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        # the request line of a login carries the token: never into a log
        log.debug("web %s: %s", self.address_string(), _TOKEN_IN_URL.sub(r"\1<token>", format % args))

    def _send(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        # no framing by other sites (clickjacking), no sniffing, no token in a Referer
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Content-Security-Policy", _CSP)
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any, headers: dict[str, str] | None = None) -> None:
        self._send(status, json.dumps(obj).encode("utf-8"), "application/json; charset=utf-8", headers)

    def _guard(self, fn) -> None:
        try:
            self._check_host()
            fn()
        except _HTTPError as exc:
            headers = {"WWW-Authenticate": 'Bearer realm="corobot"'} if exc.status == 401 else None
            if exc.status in (401, 403, 415, 421):
                log.info(
                    "web operator: refused %s %s from %s: %d %s",
                    self.command,
                    self.path.split("?", 1)[0],
                    self.address_string(),
                    exc.status,
                    exc.message,
                )
            self._json(exc.status, {"error": exc.message}, headers)
        except (BrokenPipeError, ConnectionResetError):
            pass
        except Exception as exc:  # noqa: BLE001 - the server must outlive any request
            log.exception("web operator: error handling %s %s", self.command, self.path)
            try:
                self._json(500, {"error": f"internal error: {type(exc).__name__}: {exc}"})
            except OSError:
                pass

    def do_GET(self) -> None:  # noqa: N802 - http.server's naming
        self._guard(self._get)

    do_HEAD = do_GET

    def do_POST(self) -> None:  # noqa: N802
        self._guard(self._post)

    def _not_allowed(self) -> None:
        self.close_connection = True  # a body, if any, is not read
        raise _HTTPError(405, f"method {self.command} not allowed (GET, HEAD, POST)")

    def do_PUT(self) -> None:  # noqa: N802
        self._guard(self._not_allowed)

    do_DELETE = do_PATCH = do_OPTIONS = do_PUT

    # -- the checks --------------------------------------------------------

    def _check_host(self) -> None:
        host = self.headers.get("Host")
        if not self.operator.host_allowed(host):
            self.close_connection = True
            raise _HTTPError(
                421,
                f"this server does not answer to Host {host!r}: open "
                f"{self.operator.url} (a page on another name may be a DNS-rebinding attack)",
            )

    def _cookie_token(self) -> str | None:
        raw = self.headers.get("Cookie")
        if not raw:
            return None
        jar = http.cookies.SimpleCookie()
        try:
            jar.load(raw)
        except http.cookies.CookieError:
            return None
        morsel = jar.get(self.operator.cookie_name)
        return morsel.value if morsel is not None else None

    def _bearer_token(self) -> str | None:
        auth = self.headers.get("Authorization", "")
        scheme, _, value = auth.partition(" ")
        return value.strip() if scheme.lower() == "bearer" and value.strip() else None

    def _check_login(self) -> None:
        op = self.operator
        for candidate in (self._bearer_token(), self._cookie_token()):
            if op.token_ok(candidate):
                return
        self.close_connection = self.command == "POST"  # the body is not read
        raise _HTTPError(
            401,
            f"log in first: open the link with ?token=... that the station printed on its "
            f'console ("web operator: to label images, open {op.url}?token=..."), or send '
            f"Authorization: Bearer <token>",
        )

    def _check_cross_site(self) -> None:
        """For state-changing requests: same-origin and JSON only."""
        origin = self.headers.get("Origin")
        own = f"http://{self.headers.get('Host', '').strip().lower()}"
        if origin is not None and origin.strip().lower() != own:
            self.close_connection = True
            raise _HTTPError(403, f"cross-site request refused: Origin {origin!r} is not {own!r}")
        ctype = self.headers.get("Content-Type", "")
        if ctype.split(";", 1)[0].strip().lower() != "application/json":
            self.close_connection = True
            raise _HTTPError(415, f"Content-Type must be application/json, got {ctype or 'none'!r}")

    def _login(self, query: str) -> bool:
        """``/?token=...``: set the cookie and redirect to the page. False if the URL has no token."""
        tokens = urllib.parse.parse_qs(query).get("token")
        if not tokens:
            return False
        op = self.operator
        if not op.token_ok(tokens[0]):
            raise _HTTPError(
                401,
                "wrong token: open the link the station printed on its console "
                '("web operator: to label images, open ...?token=...")',
            )
        cookie = f"{op.cookie_name}={op.token}; Path=/; HttpOnly; SameSite=Strict"
        op.note_login()
        self._send(303, b"", "text/plain; charset=utf-8", {"Location": "/", "Set-Cookie": cookie})
        return True

    # -- the endpoints -----------------------------------------------------

    # -- the endpoints -----------------------------------------------------

    def _get(self) -> None:
        path, _, query = self.path.partition("?")
        if path in ("/", "/index.html") and self._login(query):
            return
        self._check_login()
        if path in ("/", "/index.html"):
            path = "/static/index.html"
        if path == "/api/state":
            self._json(200, self.operator.state_json(count_visit=True))
        elif (m := _STATIC_PATH.match(path)) and m.group(1) in STATIC_FILES:
            self._send(200, _static(m.group(1)), STATIC_FILES[m.group(1)])
        elif m := _IMAGE_PATH.match(path):
            data = self.operator.image_bytes(int(m.group(1)))
            if data is None:
                raise _HTTPError(404, f"no image {m.group(1)}")
            self._send(200, data, _image_type(data))
        else:
            raise _HTTPError(404, f"no such page {path!r} (try /, /api/state, /images/<id>.jpg)")

    def _post(self) -> None:
        path = self.path.split("?", 1)[0]
        self._check_login()
        self._check_cross_site()
        length_text = self.headers.get("Content-Length")
        try:
            length = int(length_text) if length_text is not None else 0
        except ValueError:
            length = -1
        if length < 0:
            self.close_connection = True
            raise _HTTPError(400, f"bad Content-Length {length_text!r}")
        if length > MAX_BODY_BYTES:
            self.close_connection = True  # the body is not read: do not reuse the connection
            raise _HTTPError(413, f"body of {length} bytes is too large (at most {MAX_BODY_BYTES})")
        body = self.rfile.read(length) if length else b""
        if path == "/api/label":
            self._json(200, self.operator.answer(*parse_label_body(body)))
        elif path == "/api/undo":
            self._json(200, self.operator.undo(parse_undo_body(body)))
        elif path == "/api/detail":
            self._json(200, self.operator.more_detail(parse_undo_body(body)))
        else:
            raise _HTTPError(404, f"no such endpoint {path!r} (POST /api/label, /api/undo, /api/detail)")
