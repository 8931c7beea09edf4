"""The blob server: jsonblob's interface, persistence, ETags, limits and the write token."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import httpx
import pytest

pytest.importorskip("starlette")

from blob_fixture import blob_server

PLAN = {"array": ["2", "2", "3"]}


def test_post_get_put_delete_like_jsonblob() -> None:
    with blob_server() as base, httpx.Client(base_url=base) as http:
        created = http.post("/api/jsonBlob", json=PLAN)
        assert created.status_code == 201
        location = created.headers["Location"]
        assert location.startswith(f"{base}/api/jsonBlob/")
        assert created.json() == PLAN
        got = http.get(location)
        assert got.status_code == 200 and got.json() == PLAN
        assert got.headers["content-type"].startswith("application/json")
        put = http.put(location, json={"array": ["1"]})
        assert put.status_code == 200 and http.get(location).json() == {"array": ["1"]}
        assert http.delete(location).status_code == 200
        assert http.get(location).status_code == 404
        assert http.put(location, json=PLAN).status_code == 404
        assert http.delete(location).status_code == 404


def test_etag_and_if_none_match_give_304() -> None:
    with blob_server() as base, httpx.Client(base_url=base) as http:
        location = http.post("/api/jsonBlob", json=PLAN).headers["Location"]
        first = http.get(location)
        tag = first.headers["ETag"]
        again = http.get(location, headers={"If-None-Match": tag})
        assert again.status_code == 304 and again.content == b""
        http.put(location, json={"array": []})
        changed = http.get(location, headers={"If-None-Match": tag})
        assert changed.status_code == 200 and changed.headers["ETag"] != tag


def test_bad_bodies_and_limits() -> None:
    with blob_server(max_bytes=100) as base, httpx.Client(base_url=base) as http:
        bad = http.post("/api/jsonBlob", content=b"{not json", headers={"Content-Type": "application/json"})
        assert bad.status_code == 400 and "not valid JSON" in bad.json()["message"]
        big = http.post("/api/jsonBlob", json={"array": ["2"] * 100})
        assert big.status_code == 413


def test_write_token_is_enforced() -> None:
    with blob_server(write_token="s3cret") as base, httpx.Client(base_url=base) as http:
        assert http.post("/api/jsonBlob", json=PLAN).status_code == 401
        wrong = http.post("/api/jsonBlob", json=PLAN, headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 403
        ok = http.post("/api/jsonBlob", json=PLAN, headers={"Authorization": "Bearer s3cret"})
        assert ok.status_code == 201
        location = ok.headers["Location"]
        assert http.get(location).status_code == 200  # reading needs no token
        assert http.delete(location).status_code == 401


def test_blobs_survive_a_restart(tmp_path: Path) -> None:
    db = tmp_path / "blobs.sqlite3"
    with blob_server(db) as base:
        location = httpx.post(f"{base}/api/jsonBlob", json=PLAN).headers["Location"]
    blob_path = location.split("/api/")[1]
    with blob_server(db) as base:
        assert httpx.get(f"{base}/api/{blob_path}").json() == PLAN


@pytest.mark.skipif(shutil.which("curl") is None, reason="curl is not installed")
def test_curl_reads_the_api_as_documented(tmp_path: Path) -> None:
    headers, body = tmp_path / "headers.txt", tmp_path / "body.json"
    with blob_server() as base:
        subprocess.run(["curl", "-s", "-X", "POST", "-H", "Content-Type: application/json",
                        "-d", json.dumps(PLAN), "-D", str(headers), "-o", str(body), f"{base}/api/jsonBlob"],
                       check=True)
        head = headers.read_text().splitlines()
        assert head[0].startswith("HTTP/1.1 201")
        location = next(line.split(": ", 1)[1].strip() for line in head
                        if line.lower().startswith("location:"))
        assert json.loads(body.read_text()) == PLAN
        fetched = subprocess.run(["curl", "-s", "-f", location], capture_output=True, text=True, check=True)
        assert json.loads(fetched.stdout) == PLAN


def test_blob_server_command_serves_and_stops(tmp_path: Path) -> None:
    import signal
    import socket
    import sys
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    token = tmp_path / "token"
    token.write_text("t0ken\n")
    token.chmod(0o600)
    exe = str(Path(sys.executable).parent / "gridcourier")
    proc = subprocess.Popen([exe, "blob-server", "--port", str(port), "--db", str(tmp_path / "b.sqlite3"),
                             "--token-file", str(token)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                httpx.get(f"{base}/api/jsonBlob/none", timeout=0.5)
                break
            except httpx.HTTPError:
                time.sleep(0.05)
        assert httpx.post(f"{base}/api/jsonBlob", json=PLAN).status_code == 401
        ok = httpx.post(f"{base}/api/jsonBlob", json=PLAN, headers={"Authorization": "Bearer t0ken"})
        assert ok.status_code == 201
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        assert "blob server on" in out and "write token required" in out
        assert "t0ken" not in out + err  # the secret never reaches the logs
    finally:
        if proc.poll() is None:
            proc.kill()


def test_blob_server_on_a_busy_port_is_one_line_exit_2() -> None:
    import socket
    import sys

    exe = str(Path(sys.executable).parent / "gridcourier")
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        done = subprocess.run([exe, "blob-server", "--port", str(port), "--db", ":memory:"],
                              capture_output=True, text=True, check=False, timeout=30)
    assert done.returncode == 2
    assert f"cannot listen on 127.0.0.1:{port}" in done.stderr and done.stderr.count("\n") == 1


def test_answers_like_jsonblob_com_for_browsers_and_health_checks() -> None:
    with blob_server(write_token="t0k") as base, httpx.Client(base_url=base) as http:
        created = http.post("/api/jsonBlob", json=PLAN, headers={"Origin": "https://dash.example",
                                                                 "Authorization": "Bearer t0k"})
        blob_id = created.headers["X-jsonblob"]
        assert created.headers["Location"].endswith(f"/api/jsonBlob/{blob_id}")
        assert created.headers["access-control-allow-origin"] == "*"
        exposed = created.headers["access-control-expose-headers"].lower()
        assert "x-jsonblob" in exposed and "location" in exposed and "etag" in exposed
        # the preflight a browser sends before a PUT with a token
        preflight = http.options(f"/api/jsonBlob/{blob_id}", headers={
            "Origin": "https://dash.example", "Access-Control-Request-Method": "PUT",
            "Access-Control-Request-Headers": "authorization, content-type"})
        assert preflight.status_code == 200
        assert "PUT" in preflight.headers["access-control-allow-methods"]
        assert "authorization" in preflight.headers["access-control-allow-headers"].lower()
        head = http.head(f"/api/jsonBlob/{blob_id}")
        got = http.get(f"/api/jsonBlob/{blob_id}")
        assert head.status_code == 200 and head.content == b""
        assert head.headers["etag"] == got.headers["etag"]
        assert head.headers["content-length"] == got.headers["content-length"] == str(len(got.content))
        assert http.get("/health").json() == {"status": "ok"}


def test_cors_can_be_narrowed_to_named_origins() -> None:
    with blob_server(cors_origins=["https://dash.example"]) as base, httpx.Client(base_url=base) as http:
        ok = http.get("/health", headers={"Origin": "https://dash.example"})
        assert ok.headers["access-control-allow-origin"] == "https://dash.example"
        other = http.get("/health", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers


def test_without_a_token_no_other_site_writes_and_nothing_grows_without_bound() -> None:
    """Without a token it answered every origin with ``*``, took cross-site text/plain POSTs, PUT
    and DELETE, and stored without limit."""
    with blob_server(max_blobs=2, max_total_bytes=200) as base, httpx.Client(base_url=base) as http:
        mine = http.post("/api/jsonBlob", json=PLAN)
        assert mine.status_code == 201 and "access-control-allow-origin" not in mine.headers
        where = mine.headers["Location"]
        foreign = {"Origin": "https://evil.example"}
        assert http.post("/api/jsonBlob", json=PLAN, headers=foreign).status_code == 403
        assert http.put(where, json={"array": []}, headers=foreign).status_code == 403
        assert http.delete(where, headers=foreign).status_code == 403
        form = http.post("/api/jsonBlob", content=json.dumps(PLAN), headers={"Content-Type": "text/plain"})
        assert form.status_code == 415
        assert http.get(where, headers=foreign).headers.get("access-control-allow-origin") is None
        assert http.post("/api/jsonBlob", json=PLAN).status_code == 201
        full = http.post("/api/jsonBlob", json=PLAN)
        assert full.status_code == 507 and "2 blobs" in full.json()["message"]
        big = http.put(where, json={"array": ["1"] * 60})
        assert big.status_code == 507 and "200 bytes" in big.json()["message"]
        assert http.get(where).json() == PLAN  # nothing lost


def test_without_a_token_it_serves_loopback_only() -> None:
    import os
    import sys

    exe = str(Path(sys.executable).parent / "gridcourier")
    env = {k: v for k, v in os.environ.items() if k != "GRIDCOURIER_BLOB_TOKEN"}
    done = subprocess.run([exe, "blob-server", "--host", "0.0.0.0", "--port", "18999", "--db", ":memory:"],
                          capture_output=True, text=True, check=False, timeout=30, env=env)
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "loopback only" in done.stderr
