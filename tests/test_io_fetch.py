"""Tests for wsnmocap.io.fetch and ``wsnmocap data fetch broad``, against a local HTTP server on 127.0.0.1.

The server serves the BROAD subset from ../shared/data/broad (or $WSNMOCAP_BROAD);
the tests skip when it is absent.
"""

from __future__ import annotations

import hashlib
import http.server
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner

from wsnmocap.cli.data import data
from wsnmocap.io import BROAD_FILES, BROAD_REGISTRY, DEFAULT_BROAD_URL, broad_data_dir, fetch_broad
from wsnmocap.io.fetch import broad_file_names

SOURCE = broad_data_dir()
needs_data = pytest.mark.skipif(
    SOURCE is None, reason="BROAD trials not found: set WSNMOCAP_BROAD or place them in ../shared/data/broad"
)

SMALL = ["trials.json", "reference_madgwick_rmse.json"]
ONE_TRIAL = "02_undisturbed_slow_rotation_B.hdf5"


class _Server:
    """Serves the registered files at /<local name> (flat) and /<repository path>; counts requests; can corrupt files."""

    def __init__(self, root: Path):
        self.root = root
        self.requests: list[str] = []
        self.corrupt: set[str] = set()
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 (http.server API)
                outer.requests.append(self.path)
                path = self.path.lstrip("/")
                name = next((n for n, (remote, _) in BROAD_FILES.items() if path in (n, remote)), None)
                p = outer.root / name if name else None
                if p is None or not p.is_file():
                    self.send_error(404)
                    return
                body = p.read_bytes()
                if name in outer.corrupt:
                    body = body[:-1] + bytes([body[-1] ^ 0xFF])
                self.send_response(200)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.timeout = 5
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


@pytest.fixture
def server(monkeypatch):
    # A proxy from the environment must not intercept requests to 127.0.0.1.
    for var in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    with _Server(SOURCE) as s:
        yield s


# ------------------------------------------------------------------ registry
def test_registry_has_eleven_trials_and_two_json_files():
    trials = [n for n in BROAD_FILES if n.endswith(".hdf5")]
    assert len(trials) == 11
    assert set(BROAD_FILES) - set(trials) == set(SMALL)
    for name, (remote, sha) in BROAD_FILES.items():
        assert BROAD_REGISTRY[name] == f"sha256:{sha}"
        assert len(sha) == 64 and int(sha, 16) >= 0
    assert all(BROAD_FILES[n][0] == f"data_hdf5/{n}" for n in trials)
    assert DEFAULT_BROAD_URL.startswith("https://raw.githubusercontent.com/dlaidig/broad/")


@needs_data
def test_registry_checksums_match_the_local_copies():
    for name, (_, sha) in BROAD_FILES.items():
        assert hashlib.sha256((SOURCE / name).read_bytes()).hexdigest() == sha, name


def test_file_names_accept_trial_names_and_reject_unknown_ones():
    assert broad_file_names(["02_undisturbed_slow_rotation_B", "trials.json"]) == [ONE_TRIAL, "trials.json"]
    assert len(broad_file_names()) == 13
    with pytest.raises(ValueError, match="01_undisturbed_slow_rotation_A.*not a registered"):
        broad_file_names(["01_undisturbed_slow_rotation_A"])


def test_rejects_a_non_http_base_url(tmp_path):
    with pytest.raises(ValueError, match="base_url"):
        fetch_broad(tmp_path, "file:///etc/", files=SMALL)


# ------------------------------------------------------------------ downloads
@needs_data
def test_fetch_verifies_and_second_fetch_uses_the_cache(server, tmp_path):
    dest = tmp_path / "broad"
    res = fetch_broad(dest, server.url, files=SMALL + [ONE_TRIAL], flat=True, timeout=10)
    assert sorted(res.downloaded) == sorted(SMALL + [ONE_TRIAL]) and res.cached == ()
    assert len(server.requests) == 3
    for name, path in res.files.items():
        assert path == dest / name
        assert path.read_bytes() == (SOURCE / name).read_bytes()
    # Second fetch: everything from the cache, no request at all.
    res2 = fetch_broad(dest, server.url, files=SMALL + [ONE_TRIAL], flat=True, timeout=10)
    assert sorted(res2.cached) == sorted(SMALL + [ONE_TRIAL]) and res2.downloaded == ()
    assert len(server.requests) == 3


@needs_data
def test_repository_layout_requests_the_repository_paths(server, tmp_path):
    res = fetch_broad(tmp_path, server.url, files=SMALL, timeout=10)
    assert sorted(server.requests) == sorted("/" + BROAD_FILES[n][0] for n in SMALL)
    assert set(res.files) == set(SMALL)


@needs_data
def test_corrupted_download_is_rejected_and_not_saved(server, tmp_path):
    server.corrupt.add("trials.json")
    with pytest.raises(ValueError, match=r"trials\.json.*does not match its registered SHA-256"):
        fetch_broad(tmp_path, server.url, files=["trials.json"], flat=True, timeout=10)
    assert not (tmp_path / "trials.json").exists()


@needs_data
def test_corrupted_cache_file_is_fetched_again(server, tmp_path):
    (tmp_path / "trials.json").write_text("{}")
    res = fetch_broad(tmp_path, server.url, files=["trials.json"], flat=True, timeout=10)
    assert res.downloaded == ("trials.json",)
    assert (tmp_path / "trials.json").read_bytes() == (SOURCE / "trials.json").read_bytes()


@needs_data
def test_missing_file_on_server_is_a_clear_error(server, tmp_path):
    with pytest.raises(OSError, match=r"cannot download BROAD file trials\.json from http://127\.0\.0\.1"):
        fetch_broad(tmp_path, server.url + "nowhere/", files=["trials.json"], timeout=10)


# ------------------------------------------------------------------ CLI
@needs_data
def test_cli_fetch_broad(server, tmp_path):
    runner = CliRunner()
    args = ["fetch", "broad", "--dest", str(tmp_path), "--base-url", server.url, "--flat", "--timeout", "10"]
    r = runner.invoke(data, args + ["--trial", "trials.json", "--trial", "reference_madgwick_rmse.json"])
    assert r.exit_code == 0, r.output
    assert "2 downloaded" in r.output and f"WSNMOCAP_BROAD={tmp_path}" in r.output
    r = runner.invoke(data, args + ["--trial", "trials.json"])
    assert r.exit_code == 0, r.output
    assert "cached" in r.output and "0 downloaded, 1 already there" in r.output
    assert len(server.requests) == 2


@needs_data
def test_cli_reports_a_checksum_mismatch(server, tmp_path):
    server.corrupt.add("trials.json")
    r = CliRunner().invoke(
        data, ["fetch", "broad", "--dest", str(tmp_path), "--base-url", server.url, "--flat", "--trial", "trials.json"]
    )
    assert r.exit_code != 0
    assert "does not match its registered SHA-256" in r.output


def test_cli_rejects_an_unknown_trial(tmp_path):
    r = CliRunner().invoke(data, ["fetch", "broad", "--dest", str(tmp_path), "--trial", "99_nothing"])
    assert r.exit_code == 2
    assert "99_nothing" in r.output and "not a registered" in r.output
