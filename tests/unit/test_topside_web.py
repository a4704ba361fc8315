"""The web operator backend (topside/web.py): its HTTP API on a real loopback socket, and its poll contract."""

from __future__ import annotations

import http.client
import io
import json
import logging
import re
import socket
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from PIL import Image

from corobot.shared.errors import ConfigError
from corobot.shared.messages import LabelRequest
from corobot.topside.config import StationConfig
from corobot.topside.operators import OperatorSpec, build_operator, parse_operator_kinds
from corobot.topside.web import WebOperator
from tests.world_files import write_world_file

MISSION = "webtest"


def tiny_jpeg(colour=(200, 40, 40)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (16, 12), colour).save(buf, format="JPEG", quality=80)
    return buf.getvalue()


def make_request(image_id: int, stamp_s: float, jpeg: bytes, **kw) -> LabelRequest:
    fields = dict(
        mission_id=MISSION,
        image_id=image_id,
        stamp_s=stamp_s,
        north_m=10.5 + image_id,
        east_m=-3.25,
        cell_ix=3 + image_id,
        cell_iy=7,
        jpeg=jpeg,
        selector="regret",
        utility=0.125,
        rank_of=12,
    )
    fields.update(kw)
    return LabelRequest(**fields)


class FakeWall:
    """The wall clock the undo grace is measured on, advanced by hand."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def web(tmp_path):
    """No grace: a label reaches poll at once (the grace has tests of its own, with a FakeWall)."""
    images = tmp_path / "images"
    images.mkdir()
    op = WebOperator(images, host="127.0.0.1", port=0, undo_grace_s=0)
    op.setup()
    yield op
    op.close()


@pytest.fixture
def wall():
    return FakeWall()


@pytest.fixture
def graced(tmp_path, wall):
    """The default 5 s grace, on a FakeWall."""
    images = tmp_path / "images"
    images.mkdir()
    op = WebOperator(images, host="127.0.0.1", port=0, wall_clock=wall, brief="corals and anything man-made")
    assert op.undo_grace_s == 5.0
    op.setup()
    yield op
    op.close()


def ask_stored(op: WebOperator, image_id: int, stamp_s: float, **kw) -> bytes:
    """As the station does: the image on disk in <data>/images/<id>.jpg, then ask."""
    jpeg = tiny_jpeg()
    (op.images_dir / f"{image_id}.jpg").write_bytes(jpeg)
    op.ask(make_request(image_id, stamp_s, jpeg, **kw), now=stamp_s + 1.0)
    return jpeg


def bearer(op: WebOperator) -> dict[str, str]:
    return {"Authorization": f"Bearer {op.token}"}


def get(op: WebOperator, path: str):
    req = urllib.request.Request(op.url.rstrip("/") + path, headers=bearer(op))
    with urllib.request.urlopen(req, timeout=5) as resp:
        return resp.status, resp.headers.get("Content-Type"), resp.read()


def get_json(op: WebOperator, path: str):
    status, ctype, body = get(op, path)
    assert status == 200 and ctype.startswith("application/json")
    return json.loads(body)


def post(op: WebOperator, body, path: str = "/api/label", content_type: str = "application/json"):
    """``(status, parsed JSON)``, for errors too."""
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(
        op.url.rstrip("/") + path, data=data, method="POST", headers={"Content-Type": content_type, **bearer(op)}
    )
    try:
        with urllib.request.urlopen(req, timeout=5) as resp:
            return resp.status, json.loads(resp.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_pending_lists_requests_newest_first_with_why_they_were_sent(web):
    ask_stored(web, 1, 10.0)
    ask_stored(web, 2, 20.0, selector="entropy", utility=None, rank_of=None)
    data = get_json(web, "/api/state")
    assert data["operator"] == web.name == "web"
    assert [p["image_id"] for p in data["pending"]] == [2, 1]
    second, first = data["pending"]
    assert first["selector"] == "regret" and first["utility"] == pytest.approx(0.125) and first["rank_of"] == 12
    assert (first["cell_ix"], first["cell_iy"]) == (4, 7) and first["north_m"] == pytest.approx(11.5)
    assert first["asked_s"] == 11.0 and first["image_url"] == "/images/1.jpg"
    assert second["selector"] == "entropy" and second["utility"] is None and second["rank_of"] is None
    assert data["recent"] == []


def test_page_and_thumbnails_are_served(web):
    jpeg = ask_stored(web, 1, 10.0)
    status, ctype, page = get(web, "/")
    assert status == 200 and ctype.startswith("text/html")
    assert b'src="/static/console.js"' in page and b'href="/static/console.css"' in page
    status, ctype, script = get(web, "/static/console.js")
    assert status == 200 and ctype.startswith("text/javascript") and b'"/api/state"' in script
    assert b'"/api/label"' in script and b'"/api/undo"' in script
    status, ctype, css = get(web, "/static/console.css")
    assert status == 200 and ctype.startswith("text/css") and b"image-rendering: pixelated" in css
    # the files are the package's own (importlib.resources), byte for byte
    from importlib.resources import files

    assert script == files("topside").joinpath("static", "console.js").read_bytes()
    # nothing fetched from outside (no internet, no CDN): no absolute URL in a src, href, url() or fetch
    for text in (page, script, css):
        for pattern in (rb'src="http', rb'href="http', rb"url\(\s*['\"]?http", rb'fetch\(\s*"http', rb"//cdn"):
            assert re.search(pattern, text) is None, pattern
    # only the page's own origin may run scripts, styles and images
    status, headers, _ = raw(web, "GET", "/", {"Host": f"127.0.0.1:{web.port}", **bearer(web)})
    csp = headers["Content-Security-Policy"]
    assert "script-src 'self'" in csp and "default-src 'none'" in csp and "frame-ancestors 'none'" in csp
    for path in ("/static/nope.js", "/static/../web.py", "/static/index.py", "/static/"):
        with pytest.raises(urllib.error.HTTPError) as err:
            get(web, path)
        assert err.value.code == 404
    status, ctype, body = get(web, "/images/1.jpg")
    assert (status, ctype, body) == (200, "image/jpeg", jpeg) and body[:2] == b"\xff\xd8"


def test_thumbnail_falls_back_to_the_request_bytes(web):
    jpeg = tiny_jpeg((0, 0, 255))
    web.ask(make_request(5, 1.0, jpeg), now=1.0)  # no file on disk
    assert get(web, "/images/5.jpg")[2] == jpeg


def test_labels_posted_reach_poll_once(web):
    ask_stored(web, 1, 10.0)
    ask_stored(web, 2, 20.0)
    assert web.poll(30.0) == []
    assert post(web, {"image_id": 2, "interesting": True}) == (
        200,
        {"ok": True, "image_id": 2, "interesting": True, "send_in_s": 0.0},
    )
    assert post(web, {"image_id": 1, "interesting": False})[0] == 200
    assert web.poll(31.0) == [(2, True), (1, False)]
    assert web.poll(32.0) == []
    data = get_json(web, "/api/state")
    assert data["pending"] == []
    assert [(r["image_id"], r["interesting"]) for r in data["recent"]] == [(1, False), (2, True)]
    assert data["recent"][0]["utc"].endswith("+00:00") and data["recent"][0]["at_s"] == 31.0


@pytest.mark.parametrize(
    "body, status, words",
    [
        (b"not json", 400, "not JSON"),
        (b"\xff\xfe", 400, "not JSON"),
        ([1, 2], 400, "JSON object"),
        ({"image_id": 1}, 400, "missing field interesting"),
        ({"interesting": True}, 400, "missing field image_id"),
        ({"image_id": "1", "interesting": True}, 400, "image_id must be"),
        ({"image_id": 1.5, "interesting": True}, 400, "image_id must be"),
        ({"image_id": True, "interesting": True}, 400, "image_id must be"),
        ({"image_id": -1, "interesting": True}, 400, "image_id must be"),
        ({"image_id": 1, "interesting": "yes"}, 400, "interesting must be true or false"),
        ({"image_id": 1, "interesting": 1}, 400, "interesting must be true or false"),
        ({"image_id": 1, "interesting": True, "extra": 0}, 400, "unknown field(s) extra"),
        ({"image_id": 99, "interesting": True}, 404, "no label request for image 99"),
    ],
)
def test_bad_labels_are_refused_with_a_reason(web, body, status, words):
    ask_stored(web, 1, 10.0)
    code, reply = post(web, body)
    assert code == status and words in reply["error"]
    assert web.poll(11.0) == []
    # the server is still up and the request still waiting
    assert [p["image_id"] for p in get_json(web, "/api/state")["pending"]] == [1]
    assert post(web, {"image_id": 1, "interesting": True})[0] == 200
    assert web.poll(12.0) == [(1, True)]


def test_second_answer_is_a_conflict(web):
    ask_stored(web, 1, 10.0)
    assert post(web, {"image_id": 1, "interesting": True})[0] == 200
    code, reply = post(web, {"image_id": 1, "interesting": False})
    assert code == 409 and "image 1 was already labelled interesting" in reply["error"]
    assert web.poll(11.0) == [(1, True)]
    code, reply = post(web, {"image_id": 1, "interesting": False})  # polled, still answered
    assert code == 409
    assert web.poll(12.0) == []


def test_other_bad_requests(web):
    code, reply = post(web, {"image_id": 1, "interesting": True}, path="/api/nope")
    assert code == 404 and "/api/nope" in reply["error"]
    code, reply = post(web, b"x" * 20000)
    assert code == 413 and "too large" in reply["error"]
    for path in ("/nope", "/images/../../etc/passwd", "/images/7.jpg", "/images/x.jpg"):
        with pytest.raises(urllib.error.HTTPError) as err:
            get(web, path)
        assert err.value.code == 404 and "error" in json.loads(err.value.read())
    # a garbage request line: the server answers the next client as before
    with socket.create_connection(("127.0.0.1", web.port), timeout=5) as s:
        s.sendall(b"\x00\x01garbage\r\n\r\n")
        s.recv(1024)
    assert get_json(web, "/api/state")["pending"] == []


def test_asked_again_after_a_restart_appears_again(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    jpeg = tiny_jpeg()
    (images / "3.jpg").write_bytes(jpeg)
    with WebOperator(images, port=0, undo_grace_s=0) as first:
        first.ask(make_request(3, 5.0, jpeg), now=5.0)
        first.ask(make_request(4, 6.0, jpeg), now=6.0)
        assert post(first, {"image_id": 4, "interesting": True})[0] == 200
        # the station died before polling: nothing was stored for either image
    with WebOperator(
        images, port=0, undo_grace_s=0
    ) as second:  # the restarted station asks stored, unlabelled requests again
        second.ask(make_request(3, 5.0, jpeg), now=100.0)
        second.ask(make_request(4, 6.0, jpeg), now=100.0)
        assert [p["image_id"] for p in get_json(second, "/api/state")["pending"]] == [4, 3]
        assert post(second, {"image_id": 3, "interesting": False})[0] == 200
        assert second.poll(101.0) == [(3, False)]
        # the same backend asked again once its answer was delivered (a core restarted in-process)
        second.ask(make_request(3, 5.0, jpeg), now=102.0)
        assert [p["image_id"] for p in get_json(second, "/api/state")["pending"]] == [4, 3]


def test_asking_twice_is_harmless(web):
    ask_stored(web, 1, 10.0)
    ask_stored(web, 1, 10.0)
    assert len(get_json(web, "/api/state")["pending"]) == 1
    assert post(web, {"image_id": 1, "interesting": True})[0] == 200
    ask_stored(web, 1, 10.0)  # answered, not yet polled: still answered
    assert web.poll(11.0) == [(1, True)]
    assert get_json(web, "/api/state")["pending"] == []


def test_starts_on_first_use_and_close_stops_it(tmp_path):
    op = WebOperator(tmp_path, port=0)
    assert op.poll(0.0) == []  # first use starts the server
    port = op.port
    assert port != 0 and get_json(op, "/api/state")["pending"] == []
    op.close()
    op.close()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=1).close()


def test_busy_port_is_a_config_error(web, tmp_path):
    other = WebOperator(tmp_path, port=web.port)
    with pytest.raises(ConfigError, match="web_port"):
        other.setup()


def test_registered_as_operator_kind_web(tmp_path):
    assert parse_operator_kinds("web") == ("web",)
    for bad in ("web+noisy", "manual+web"):
        with pytest.raises(ConfigError, match="operator"):
            parse_operator_kinds(bad)
    config = StationConfig(operator="web", data_dir=str(tmp_path), web_port=0)
    config.validate()
    op = build_operator(config.operator_spec())
    assert isinstance(op, WebOperator) and op.port == 0 and op.host == "127.0.0.1"
    assert op.images_dir == tmp_path / "images"
    assert isinstance(build_operator(OperatorSpec(kinds=("web",))), WebOperator)
    for bad in (-1, 65536, 1.5, True):
        with pytest.raises(ConfigError, match="web_port"):
            StationConfig(operator="web", web_port=bad).validate()
    with pytest.raises(ConfigError, match="web_host"):
        StationConfig(operator="web", web_host="").validate()


def test_cli_flags(tmp_path):
    import argparse

    from corobot.topside import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    config = cli.config_from_args(parser.parse_args(["--operator", "web", "--web-port", "0", "--web-host", "::1"]))
    assert (config.operator, config.web_port, config.web_host) == ("web", 0, "::1")
    defaults = cli.config_from_args(parser.parse_args([]))
    assert (defaults.web_host, defaults.web_port) == ("127.0.0.1", 8080)


def test_with_the_station_core(tmp_path):
    """A request through StationCore reaches the page; the click becomes a stored, published Label; a restart
    re-asks."""
    from corobot.shared.messages import Label
    from corobot.topside.core import StationCore
    from corobot.topside.store import Store

    config = StationConfig(mission=MISSION, data_dir=str(tmp_path / "data"), operator="web", web_port=0)
    published: list = []
    op = build_operator(config.operator_spec())
    assert op.undo_grace_s == 5.0
    op.wall_clock = wall = FakeWall()
    with op:
        core = StationCore(config, Store(config.data_dir), op, published.append, now=0.0)
        core.handle_message(make_request(1, 1.0, tiny_jpeg()), 1.0)
        core.handle_message(make_request(2, 2.0, tiny_jpeg()), 2.0)
        assert get(op, "/images/1.jpg")[2][:2] == b"\xff\xd8"  # served from <data>/images, written by the store
        assert post(op, {"image_id": 2, "interesting": True})[0] == 200
        labels = lambda: [m for m in published if isinstance(m, Label)]  # noqa: E731
        wall.t += 4.9
        core.step(3.0)  # within the grace: nothing stored, nothing sent
        assert labels() == [] and core.labels == {}
        assert not (tmp_path / "data" / "labels.jsonl").read_text()
        wall.t += 0.1
        core.step(4.0)
        assert [(m.image_id, m.interesting, m.operator) for m in labels()] == [(2, True, "web")]
        core.close()
    with build_operator(config.operator_spec()) as op:  # restart: image 1 is still unlabelled
        core = StationCore(config, Store(config.data_dir), op, published.append, now=10.0)
        assert [p["image_id"] for p in get_json(op, "/api/state")["pending"]] == [1]
        core.close()


# -- login, cross-site and DNS-rebinding protection ---------------------------------------------


def raw(op: WebOperator, method: str, path: str, headers: dict[str, str] | None = None, body: bytes | None = None):
    """``(status, headers, body bytes)`` over http.client, every header ours to choose (Host too)."""
    conn = http.client.HTTPConnection("127.0.0.1", op.port, timeout=5)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        resp = conn.getresponse()
        return resp.status, resp.headers, resp.read()
    finally:
        conn.close()


def label_post(op, headers, body=b'{"image_id": 1, "interesting": true}'):
    base = {"Host": f"127.0.0.1:{op.port}", "Content-Type": "application/json"}
    base.update(headers)
    base = {k: v for k, v in base.items() if v is not None}
    status, hdrs, data = raw(op, "POST", "/api/label", base, body)
    return status, json.loads(data)


def test_every_request_needs_the_token(web):
    ask_stored(web, 1, 10.0)
    host = {"Host": f"127.0.0.1:{web.port}"}
    for path in ("/", "/api/state", "/images/1.jpg"):
        status, hdrs, body = raw(web, "GET", path, host)
        assert status == 401 and "token" in json.loads(body)["error"]
        assert hdrs["WWW-Authenticate"].startswith("Bearer")
        status, _, body = raw(web, "GET", path, {**host, "Authorization": "Bearer " + "x" * 43})
        assert status == 401
        status, _, body = raw(web, "GET", path, {**host, "Cookie": f"{web.cookie_name}={'y' * 43}"})
        assert status == 401
    assert label_post(web, {"Authorization": None})[0] == 401
    assert label_post(web, {"Authorization": "Bearer wrong-wrong-wrong-wrong"})[0] == 401
    assert label_post(web, {"Authorization": "Basic " + web.token})[0] == 401
    assert web.poll(11.0) == []
    status, _, body = raw(web, "GET", "/?token=not-the-token-at-all", host)
    assert status == 401 and "wrong token" in json.loads(body)["error"]
    # still waiting, and the right token gets the label through
    assert label_post(web, bearer(web)) == (200, {"ok": True, "image_id": 1, "interesting": True, "send_in_s": 0.0})
    assert web.poll(12.0) == [(1, True)]


def test_the_token_url_logs_in_with_a_strict_httponly_cookie(web, caplog):
    ask_stored(web, 1, 10.0)
    assert web.login_url == f"http://127.0.0.1:{web.port}/?token={web.token}"
    host = {"Host": f"127.0.0.1:{web.port}"}
    status, hdrs, _ = raw(web, "GET", f"/?token={web.token}", host)
    assert status == 303 and hdrs["Location"] == "/"
    cookie = hdrs["Set-Cookie"]
    attrs = {a.strip().lower() for a in cookie.split(";")}
    assert cookie.startswith(f"{web.cookie_name}={web.token};")
    assert {"httponly", "samesite=strict", "path=/"} <= attrs
    jar = {"Cookie": cookie.split(";", 1)[0]}
    status, hdrs, body = raw(web, "GET", "/", {**host, **jar})
    assert status == 200 and b"Is this interesting?" in body and hdrs["X-Frame-Options"] == "DENY"
    status, _, body = raw(web, "GET", "/api/state", {**host, **jar})
    assert status == 200 and [p["image_id"] for p in json.loads(body)["pending"]] == [1]
    assert label_post(web, {**jar, "Origin": f"http://127.0.0.1:{web.port}"})[0] == 200
    assert web.poll(11.0) == [(1, True)]


def test_the_login_link_is_logged_at_warning_and_tokens_differ_per_start(tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="corobot.topside.web"):
        with WebOperator(tmp_path, port=0) as a, WebOperator(tmp_path, port=0) as b:
            assert a.token != b.token and len(a.token) >= 32
            assert a.cookie_name != b.cookie_name
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert any(f"open http://127.0.0.1:{a.port}/?token={a.token}" in line for line in lines)


def test_a_fixed_token_from_a_file(tmp_path):
    path = tmp_path / "token"
    path.write_text("my-own-fixed-token-0123456789\n")
    with WebOperator(tmp_path, port=0, token_file=path) as op:
        assert op.token == "my-own-fixed-token-0123456789"
        assert get_json(op, "/api/state")["pending"] == []
    for bad in ("", "short", "has space in it 0123456789", "semi;colon;0123456789abc"):
        path.write_text(bad)
        with pytest.raises(ConfigError, match="web_token_file"):
            WebOperator(tmp_path, port=0, token_file=path)
    with pytest.raises(ConfigError, match="web_token_file"):
        WebOperator(tmp_path, port=0, token_file=tmp_path / "missing")


@pytest.mark.parametrize(
    "ctype",
    [
        "text/plain",
        "text/plain;charset=UTF-8",
        "application/x-www-form-urlencoded",
        "multipart/form-data; boundary=x",
        None,
    ],
)
def test_a_post_that_is_not_json_is_refused(web, ctype):
    """What a cross-site <form> can send (text/plain with a JSON-looking body) is not a label."""
    ask_stored(web, 1, 10.0)
    code, reply = label_post(web, {**bearer(web), "Content-Type": ctype})
    assert code == 415 and "application/json" in reply["error"]
    assert web.poll(11.0) == []
    assert label_post(web, {**bearer(web), "Content-Type": "application/json; charset=utf-8"})[0] == 200


@pytest.mark.parametrize(
    "origin",
    ["http://evil.example", "null", "http://127.0.0.1:1", "https://127.0.0.1:{port}", "http://localhost:{port}"],
)
def test_a_cross_site_origin_is_refused(web, origin):
    ask_stored(web, 1, 10.0)
    code, reply = label_post(web, {**bearer(web), "Origin": origin.format(port=web.port)})
    assert code == 403 and "cross-site" in reply["error"]
    assert web.poll(11.0) == []
    # the page's own origin (what a browser sends for the page's own fetch), or none (curl), is fine
    assert label_post(web, {**bearer(web), "Origin": f"http://127.0.0.1:{web.port}"})[0] == 200
    assert web.poll(12.0) == [(1, True)]


@pytest.mark.parametrize(
    "host",
    [
        "evil.example:{port}",
        "evil.example",
        "127.0.0.1:1",
        "127.0.0.1",
        "127.0.0.1.evil.example:{port}",
        "10.0.0.7:{port}",
        "[::2]:{port}",
        "",
        "localhost:{port}:x",
    ],
)
def test_a_wrong_host_header_is_refused(web, host):
    """DNS rebinding: a page on evil.example whose name now resolves to 127.0.0.1 sends Host: evil.example."""
    ask_stored(web, 1, 10.0)
    header = host.format(port=web.port)
    status, _, body = raw(web, "GET", "/api/state", {"Host": header, **bearer(web)})
    assert status == 421 and "Host" in json.loads(body)["error"]
    code, reply = label_post(web, {**bearer(web), "Host": header})
    assert code == 421
    assert web.poll(11.0) == []


def test_the_names_it_answers_to(web):
    for host in (f"127.0.0.1:{web.port}", f"localhost:{web.port}", f"LOCALHOST:{web.port}"):
        status, _, body = raw(web, "GET", "/api/state", {"Host": host, **bearer(web)})
        assert status == 200, host
    wide = WebOperator(web.images_dir, host="0.0.0.0", port=web.port)  # not started: the check alone
    assert wide.host_allowed(f"192.168.1.20:{web.port}") and wide.host_allowed(f"{socket.gethostname()}:{web.port}")
    assert not wide.host_allowed(f"evil.example:{web.port}")
    named = WebOperator(web.images_dir, host="topside.lan", port=8080)
    assert named.host_allowed("topside.lan:8080") and named.host_allowed("localhost:8080")
    assert not named.host_allowed("192.168.1.20:8080") and not named.host_allowed("topside.lan:8081")
    assert WebOperator(web.images_dir, host="127.0.0.1", port=80).host_allowed("localhost")


def test_other_methods_and_the_server_survives_refusals(web):
    status, _, body = raw(web, "DELETE", "/api/label", {"Host": f"127.0.0.1:{web.port}", **bearer(web)})
    assert status == 405 and "not allowed" in json.loads(body)["error"]
    for _ in range(3):
        assert label_post(web, {"Origin": "http://evil.example"})[0] == 401
        assert label_post(web, {**bearer(web), "Host": "evil.example"})[0] == 421
    assert get_json(web, "/api/state")["pending"] == []


# -- undo within the grace ------------------------------------------------------------------------


def test_a_label_is_held_for_the_grace_and_poll_does_not_release_it_before(graced, wall):
    ask_stored(graced, 1, 10.0)
    code, reply = post(graced, {"image_id": 1, "interesting": True})
    assert code == 200 and reply["send_in_s"] == 5.0
    for dt in (0.0, 2.5, 4.999):
        wall.t = 1000.0 + dt
        assert graced.poll(11.0 + dt) == [], dt
    state = get_json(graced, "/api/state")
    assert state["pending"] == [] and [h["image_id"] for h in state["held"]] == [1]
    assert state["held"][0]["send_in_s"] == pytest.approx(0.001, abs=1e-6)
    assert [(r["image_id"], r["status"]) for r in state["recent"]] == [(1, "held")]
    wall.t = 1005.0
    assert graced.poll(16.0) == [(1, True)]
    assert graced.poll(17.0) == []
    wall.t += 100.0
    assert graced.poll(18.0) == []
    # gone to the station: too late to undo, and a second label is a conflict
    code, reply = post(graced, {"image_id": 1}, path="/api/undo")
    assert code == 409 and "too late to undo image 1" in reply["error"] and "t = 16 s" in reply["error"]
    code, reply = post(graced, {"image_id": 1, "interesting": False})
    assert code == 409 and "already labelled interesting at t = 16 s" in reply["error"]
    assert [(r["image_id"], r["status"], r["at_s"]) for r in get_json(graced, "/api/state")["recent"]] == [
        (1, "sent", 16.0)
    ]


def test_undo_within_the_grace_sends_nothing_and_the_image_waits_again(graced, wall):
    ask_stored(graced, 1, 10.0)
    ask_stored(graced, 2, 12.0)
    assert post(graced, {"image_id": 1, "interesting": True})[0] == 200
    assert post(graced, {"image_id": 2, "interesting": False})[0] == 200
    code, reply = post(graced, {"image_id": 1, "interesting": False})
    assert code == 409 and "undo it first" in reply["error"]
    wall.t += 4.0
    assert post(graced, {"image_id": 1}, path="/api/undo") == (200, {"ok": True, "image_id": 1})
    state = get_json(graced, "/api/state")
    assert [p["image_id"] for p in state["pending"]] == [1] and [h["image_id"] for h in state["held"]] == [2]
    assert state["pending"][0]["received_s"] == 11.0  # it keeps its age
    wall.t += 100.0
    assert graced.poll(20.0) == [(2, False)]  # the undone label never leaves
    assert graced.poll(21.0) == []
    # labelled again: a fresh grace, then the new answer
    assert post(graced, {"image_id": 1, "interesting": False})[0] == 200
    wall.t += 4.9
    assert graced.poll(22.0) == []
    wall.t += 0.1
    assert graced.poll(23.0) == [(1, False)]


@pytest.mark.parametrize(
    "body, status, words",
    [
        ({"image_id": 7}, 404, "no label for image 7"),
        ({"image_id": 1}, 409, "image 1 has no label to undo"),
        ({}, 400, "missing field image_id"),
        ({"image_id": "1"}, 400, "image_id must be a non-negative integer"),
        ({"image_id": 1, "interesting": True}, 400, "unknown field(s) interesting"),
        (b"[", 400, "not JSON"),
    ],
)
def test_bad_undos_are_refused_with_a_reason(graced, wall, body, status, words):
    ask_stored(graced, 1, 10.0)
    code, reply = post(graced, body, path="/api/undo")
    assert code == status and words in reply["error"]
    assert [p["image_id"] for p in get_json(graced, "/api/state")["pending"]] == [1]


def test_grace_and_brief_are_checked(tmp_path):
    for bad in (-1, 601, float("nan"), "5"):
        with pytest.raises(ConfigError, match="undo_grace_s"):
            WebOperator(tmp_path, port=0, undo_grace_s=bad)
    with pytest.raises(ConfigError, match="brief"):
        WebOperator(tmp_path, port=0, brief="x" * 301)
    assert WebOperator(tmp_path, port=0, brief="  corals\n and  wrecks ").brief == "corals and wrecks"


# -- what the page shows besides the questions ------------------------------------------------------


def telemetry(t, north, east, **kw):
    from corobot.shared.messages import Telemetry

    fields = dict(
        mission_id=MISSION,
        stamp_s=t,
        north_m=north,
        east_m=east,
        depth_m=12.0,
        heading_rad=0.25,
        mission_step=int(t),
        reward_collected=3,
        reward_estimated=4.5,
        labels_known=2,
        queries_pending=1,
        queue_depth=0,
        state="running",
        autopilot_ok=True,
    )
    fields.update(kw)
    return Telemetry(**fields)


def test_state_json_mission_track_link_and_waiting(graced, wall):
    from corobot.shared.messages import Ack, Heartbeat, MissionStatus

    state = get_json(graced, "/api/state")
    assert state["brief"] == "corals and anything man-made" and state["undo_grace_s"] == 5.0
    assert state["mission"] is None and state["track"] == [] and state["waiting"] is None
    assert state["link"]["vehicle_heard_s"] is None and not state["ended"]
    graced.observe(telemetry(5.0, 1.0, 2.0), 5.0)
    graced.observe(telemetry(6.0, 1.05, 2.0), 6.0)  # under TRACK_MIN_STEP_M: not a new point
    graced.observe(telemetry(7.0, 3.0, 4.0), 7.0)
    graced.observe(Heartbeat(mission_id=MISSION, node="vehicle", stamp_s=8.0, seq=3), 8.0)
    ask_stored(graced, 1, 10.0)  # asked at 11
    ask_stored(graced, 2, 12.0)  # asked at 13
    graced.poll(40.0)
    state = get_json(graced, "/api/state")
    assert state["now_s"] == 40.0 and state["utc"].endswith("+00:00")
    assert state["track"] == [[1.0, 2.0], [3.0, 4.0]]
    m = state["mission"]
    assert (m["state"], m["step"], m["reward_collected"], m["labels_known"], m["queries_pending"]) == (
        "running",
        7,
        3,
        2,
        1,
    )
    assert state["waiting"] == {"image_id": 1, "since_s": 11.0, "age_s": 29.0, "count": 2}
    assert state["link"]["heard_s"] == {"telemetry": 7.0, "heartbeat": 8.0}
    assert state["link"]["vehicle_heard_ago_s"] == 32.0
    assert {i["image_id"]: i["status"] for i in state["images"]} == {1: "waiting", 2: "waiting"}
    # a label, sent after the grace, then acknowledged by the vehicle
    assert post(graced, {"image_id": 1, "interesting": True})[0] == 200
    assert {i["image_id"]: i["status"] for i in get_json(graced, "/api/state")["images"]}[1] == "held"
    wall.t += 5.0
    assert graced.poll(41.0) == [(1, True)]
    state = get_json(graced, "/api/state")
    assert state["link"]["labels_sent"] == 1 and state["link"]["unacked"] == [1]
    assert state["waiting"]["image_id"] == 2
    graced.observe(Ack(mission_id=MISSION, acked_type="Label", acked_id=1, stamp_s=44.0), 45.0)
    graced.poll(50.0)
    state = get_json(graced, "/api/state")
    assert state["link"]["unacked"] == [] and state["link"]["last_label_acked_ago_s"] == 5.0
    assert state["recent"][0]["status"] == "acked" and state["recent"][0]["acked_s"] == 45.0
    assert {i["image_id"]: i["status"] for i in state["images"]} == {1: "interesting", 2: "waiting"}
    # the mission ends: nobody is waited for, and the page is not asked to label
    graced.observe(MissionStatus(mission_id=MISSION, stamp_s=60.0, state="done", step=150, detail="done"), 60.0)
    state = get_json(graced, "/api/state")
    assert state["ended"] and state["mission"]["state"] == "done" and state["mission"]["step"] == 150
    assert state["waiting"] is None
    code, reply = post(graced, {"image_id": 2, "interesting": True})
    assert code == 409 and "mission has ended (done)" in reply["error"]


def test_the_track_stays_bounded_and_keeps_the_newest_point():
    from corobot.topside.mission_view import TRACK_MAX_POINTS, MissionView

    view = MissionView()
    for i in range(3 * TRACK_MAX_POINTS):
        view.observe(telemetry(float(i), float(i), 0.0), float(i))
    assert TRACK_MAX_POINTS // 2 <= len(view.track) <= TRACK_MAX_POINTS
    assert view.track[-1] == (3.0 * TRACK_MAX_POINTS - 1, 3.0 * TRACK_MAX_POINTS - 1, 0.0)
    assert view.track[0] == (0.0, 0.0, 0.0)
    assert all(a[0] < b[0] for a, b in zip(view.track, view.track[1:]))


@pytest.mark.parametrize(
    "selector, utility, rank_of, words",
    [
        (
            "regret",
            0.0454,
            65,
            "Sent because knowing its label is expected to change the planned route most (regret: "
            "0.0454 more interesting cells expected on the route); best of 65 candidates",
        ),
        (
            "regret",
            0.0,
            65,
            "no label is expected to change the planned route yet (utility 0): the candidates tied "
            "and the oldest was sent; all 65 candidates tied",
        ),
        (
            "entropy",
            0.6931471805599453,
            9,
            "least sure whether it is interesting (uncertainty 100% of the most possible); best of 9 candidates",
        ),
        (
            "infogain",
            1.5,
            3,
            "teach the vehicle most about where the interesting places are "
            "(information gain 1.5 nats: the drop in the map's summed entropy)",
        ),
        ("uniform", 4.0, 5, "it is the newest image"),
        ("random", 0.3, 5, "Picked at random among the unlabelled images (random: the baseline selector); one of 5"),
        ("regret", None, None, "no label is expected to change the planned route"),
        ("regret", 0.02, 1, "; the only candidate"),
    ],
)
def test_why_an_image_was_sent_in_words(selector, utility, rank_of, words):
    from corobot.topside.mission_view import explain_why

    assert words in explain_why(selector, utility, rank_of)


def test_history_track_and_images_come_back_after_a_station_restart(tmp_path):
    """labels.jsonl, acks.jsonl, requests.jsonl and telemetry.jsonl, read back by a new station's console."""
    from corobot.shared.messages import Ack
    from corobot.topside.core import StationCore
    from corobot.topside.store import Store

    config = StationConfig(mission=MISSION, data_dir=str(tmp_path), operator="web", web_port=0)
    wall = FakeWall()
    first = WebOperator(tmp_path / "images", port=0, wall_clock=wall)
    with first:
        core = StationCore(config, Store(tmp_path), first, lambda msg: None, now=0.0)
        for t, n in ((1.0, 0.0), (2.0, 2.0), (3.0, 4.0)):
            core.handle_message(telemetry(t, n, 1.0), t)
        for iid in (1, 2, 3):
            core.handle_message(make_request(iid, 3.0 + iid, tiny_jpeg()), 3.0 + iid)
        assert post(first, {"image_id": 2, "interesting": True})[0] == 200
        assert post(first, {"image_id": 1, "interesting": False})[0] == 200
        wall.t += 5.0
        core.step(10.0)
        core.handle_message(Ack(mission_id=MISSION, acked_type="Label", acked_id=2, stamp_s=11.0), 12.0)
        assert post(first, {"image_id": 3, "interesting": True})[0] == 200  # held when the station stops
        before = get_json(first, "/api/state")
        core.close()
    assert [(r["image_id"], r["status"]) for r in before["recent"]] == [(3, "held"), (1, "sent"), (2, "acked")]
    second = WebOperator(tmp_path / "images", port=0, wall_clock=wall)
    with second:
        core = StationCore(config, Store(tmp_path), second, lambda msg: None, now=20.0)
        core.step(20.0)
        after = get_json(second, "/api/state")
        # the held label was never sent: asked again; the two sent are the history, in the order given
        assert [(r["image_id"], r["interesting"], r["status"], r["at_s"]) for r in after["recent"]] == [
            (1, False, "sent", 10.0),
            (2, True, "acked", 10.0),
        ]
        assert after["recent"][1]["acked_s"] == 12.0 and after["recent"][0]["cell_ix"] == 4
        assert [p["image_id"] for p in after["pending"]] == [3] and after["pending"][0]["received_s"] == 6.0
        assert after["track"] == before["track"] == [[0.0, 1.0], [2.0, 1.0], [4.0, 1.0]]
        assert after["mission"]["state"] == "running" and after["mission"]["step"] == 3
        assert {i["image_id"]: i["status"] for i in after["images"]} == {
            1: "not interesting",
            2: "interesting",
            3: "waiting",
        }
        assert after["link"]["labels_sent"] == 2 and after["link"]["unacked"] == [1]
        code, reply = post(second, {"image_id": 2, "interesting": False})
        assert code == 409 and "already labelled interesting at t = 10 s" in reply["error"]
        core.close()


def test_the_core_shows_the_operator_what_the_vehicle_says_and_survives_a_faulty_display(tmp_path):
    import numpy as np

    from corobot.shared.messages import Heartbeat
    from corobot.topside.core import StationCore
    from corobot.topside.operators import OracleOperator
    from corobot.topside.store import Store

    class Showing(OracleOperator):
        def __init__(self):
            super().__init__(np.ones((10, 10), dtype=bool))
            self.seen = []

        def observe(self, message, now):
            self.seen.append((type(message).__name__, now))
            if len(self.seen) == 2:
                raise RuntimeError("display broke")

    op = Showing()
    published = []
    config = StationConfig(mission=MISSION, data_dir=str(tmp_path))
    core = StationCore(config, Store(tmp_path), op, published.append, now=0.0)
    core.handle_message(telemetry(1.0, 0.0, 0.0), 1.0)
    core.handle_message(make_request(1, 2.0, tiny_jpeg()), 2.0)  # observe raises: still stored, acked, asked
    core.handle_message(Heartbeat(mission_id=MISSION, node="vehicle", stamp_s=3.0, seq=0), 3.0)
    core.step(4.0)
    assert op.seen == [("Telemetry", 1.0), ("LabelRequest", 2.0), ("Heartbeat", 3.0)]
    assert core.counters.operator_errors == 1 and 1 in core.requests and 1 in core.labels
    core.close()


def test_cli_console_flags_and_the_world_geometry(tmp_path):
    import argparse

    import numpy as np

    from corobot.topside import cli

    world = tmp_path / "world.npz"
    write_world_file(world, np.zeros((30, 20), dtype=bool), cell_size_m=2.5)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args(
        [
            "--operator",
            "web",
            "--web-port",
            "0",
            "--brief",
            "red crabs",
            "--undo-grace-s",
            "2",
            "--world",
            str(world),
            "--data",
            str(tmp_path / "d"),
        ]
    )
    op = cli.console_operator(cli.config_from_args(args), args)
    assert (op.brief, op.undo_grace_s, op.port) == ("red crabs", 2.0, 0)
    assert op.view.area == {"nx": 30, "ny": 20, "cell_size_m": 2.5, "origin_north_m": 0.0, "origin_east_m": 0.0}
    assert op.images_dir == tmp_path / "d" / "images"
    args = parser.parse_args(["--operator", "web"])
    op = cli.console_operator(cli.config_from_args(args), args)
    assert op.undo_grace_s == 5.0 and op.brief == "" and op.view.area is None
    for flags in (["--brief", "x"], ["--undo-grace-s", "1"]):
        args = parser.parse_args(["--operator", "oracle", *flags])
        with pytest.raises(ConfigError, match="is for the web console"):
            cli.console_operator(cli.config_from_args(args), args)
    args = parser.parse_args(["--operator", "web", "--undo-grace-s", "-1"])
    with pytest.raises(ConfigError, match="undo_grace_s"):
        cli.console_operator(cli.config_from_args(args), args)
    toml = tmp_path / "station.toml"
    toml.write_text('operator = "web"\nbrief = "sponges"\nundo_grace_s = 3.5\nweb_port = 0\n')
    args = parser.parse_args(["--config", str(toml)])
    op = cli.console_operator(cli.config_from_args(args), args)
    assert (op.brief, op.undo_grace_s) == ("sponges", 3.5)  # the TOML keys reach the console
    from corobot.topside.config import StationConfig
    from corobot.topside.web import DEFAULT_UNDO_GRACE_S

    assert StationConfig().undo_grace_s == DEFAULT_UNDO_GRACE_S


def test_damaged_records_in_the_data_folder_are_skipped_not_shown(tmp_path):
    """A hand-edited or damaged line must not break the page: each is checked as the message it claims to be."""
    good = {
        "type": "Telemetry",
        "mission_id": MISSION,
        "stamp_s": 1.0,
        "north_m": 1.0,
        "east_m": 2.0,
        "depth_m": 3.0,
        "heading_rad": 0.0,
        "mission_step": 4,
        "reward_collected": 0,
        "reward_estimated": 0.0,
        "labels_known": 0,
        "queries_pending": 0,
        "queue_depth": 0,
        "state": "running",
        "autopilot_ok": True,
        "received_s": 5.0,
    }
    bad = [
        good | {"mission_step": "x"},
        good | {"north_m": "NaN"},
        good | {"state": "flying"},
        {"type": "MissionStatus", "state": "done", "step": -1, "received_s": 6.0},
        good | {"received_s": "soon"},
        {"type": "Telemetry"},
        [1, 2],
    ]
    lines = [json.dumps(r) for r in [good, *bad]] + ['{"type": "Telemetry", "north_m": 1e999}', "not json"]
    (tmp_path / "telemetry.jsonl").write_text("\n".join(lines) + "\n")
    (tmp_path / "requests.jsonl").write_text(json.dumps({"type": "LabelRequest", "image_id": 1, "north_m": "x"}) + "\n")
    (tmp_path / "labels.jsonl").write_text(
        json.dumps({"type": "Label", "image_id": 1, "interesting": True, "stamp_s": "later"}) + "\n"
    )
    with WebOperator(tmp_path / "images", port=0) as op:
        state = get_json(op, "/api/state")
    assert state["track"] == [[1.0, 2.0]] and state["mission"]["step"] == 4 and not state["ended"]
    assert state["images"] == [] and [(r["image_id"], r["at_s"]) for r in state["recent"]] == [(1, None)]


def test_the_console_records_who_used_it_and_a_restart_counts_on(tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    record = tmp_path / "console-visits.json"
    with WebOperator(images, port=0, undo_grace_s=0) as op:
        host = {"Host": f"127.0.0.1:{op.port}"}
        assert raw(op, "GET", "/?token=wrong-wrong-wrong-wrong", host)[0] == 401
        assert not record.exists()  # a wrong token is nobody
        assert raw(op, "GET", f"/?token={op.token}", host)[0] == 303
        assert json.loads(record.read_text())["logins"] == 1  # written at once: a killed station keeps it
        ask_stored(op, 1, 10.0)
        for _ in range(3):
            get_json(op, "/api/state")
        assert post(op, {"image_id": 1, "interesting": True})[0] == 200
    seen = json.loads(record.read_text())
    assert (seen["logins"], seen["state_requests"], seen["labels_given"]) == (1, 3, 1)
    assert seen["first_login_utc"] == seen["last_login_utc"] is not None
    with WebOperator(images, port=0, undo_grace_s=0) as again:
        assert raw(again, "GET", f"/?token={again.token}", {"Host": f"127.0.0.1:{again.port}"})[0] == 303
    seen = json.loads(record.read_text())
    assert seen["logins"] == 2 and seen["labels_given"] == 1


def test_the_state_carries_the_stations_trust_in_the_link(tmp_path):
    """Issue 17: the run, the handshake and the refusals by reason (Edge.trust) reach the console's state as
    the station's loop left them; the page's link panel shows them (console.js trustRows)."""
    from corobot.shared import auth
    from corobot.shared.codec import encode
    from corobot.shared.keyfile import write_key_file
    from corobot.shared.messages import Heartbeat
    from corobot.topside.station import TopsideStation

    write_key_file(tmp_path / "m.key")
    config = StationConfig(
        mission=MISSION,
        data_dir=str(tmp_path / "data"),
        operator="web",
        web_port=0,
        key_file=str(tmp_path / "m.key"),
        listen=("tcp/127.0.0.1:0",),
    )
    op = build_operator(config.operator_spec())
    with op:
        assert get_json(op, "/api/state")["link"]["trust"] is None  # before the station's first loop
        station = TopsideStation(config, operator=op)
        station.setup()
        try:
            station.step(0.0)
            trust = get_json(op, "/api/state")["link"]["trust"]
            assert trust["state"] == "waiting" and trust["run"] == station.edge.trust()["run"]
            hb = encode(Heartbeat(mission_id=MISSION, node="vehicle", stamp_s=0.0, seq=0))
            for _ in range(2):
                station._inbox.put(("k", auth.seal(bytes(32), auth.Sender.VEHICLE, 7, hb)), 40)
            station.step(0.0)
            trust = get_json(op, "/api/state")["link"]["trust"]
            # a compact envelope before any vehicle hello: refused as another run's, and the line says what to do
            assert trust["refused"] == {"other-run": 2} and "most other-run" in trust["line"]
            assert "fresh --data" in trust["line"]
        finally:
            station.shutdown()
    page = (Path(__file__).resolve().parents[2] / "topside" / "static" / "console.js").read_text()
    assert "trustRows(l.trust)" in page and '["authentication", t.line' in page
