"""The container healthcheck (service/healthcheck.py): which port it probes, and what it answers."""

from __future__ import annotations

import http.server
import threading

import pytest

from scenepolicy.service import healthcheck as hc


@pytest.mark.parametrize("argv, env, expected", [
    (["/opt/venv/bin/python", "/opt/venv/bin/scenepolicy", "serve", "--port", "9000"], {"SCENEPOLICY_PORT": "8000"}, ("127.0.0.1", 9000)),
    (["/opt/venv/bin/scenepolicy", "serve", "--port=9100", "--host", "0.0.0.0"], {}, ("127.0.0.1", 9100)),
    (["scenepolicy", "serve", "--port", "9000", "--port", "9001"], {}, ("127.0.0.1", 9001)),   # argparse: last wins
    (["scenepolicy", "serve"], {"SCENEPOLICY_PORT": "8123", "SCENEPOLICY_HOST": "0.0.0.0"}, ("127.0.0.1", 8123)),
    (None, {}, ("127.0.0.1", 8000)),
    (["scenepolicy", "serve", "--host", "10.1.2.3"], {}, ("10.1.2.3", 8000)),
    (["scenepolicy", "serve", "--host", "::"], {}, ("127.0.0.1", 8000)),
    (["scenepolicy", "serve", "--host", "fd00::5"], {"SCENEPOLICY_PORT": "9000"}, ("[fd00::5]", 9000)),
])
def test_target_follows_flags_then_environment(argv, env, expected):
    assert hc.target(argv, env) == expected


def test_target_rejects_a_non_numeric_port():
    with pytest.raises(ValueError, match="'nine' is not a number"):
        hc.target(["scenepolicy", "serve", "--port", "nine"], {})


def test_is_serve_command():
    assert hc.is_serve_command(["/opt/venv/bin/python", "/opt/venv/bin/scenepolicy", "serve", "--port", "1"])
    assert hc.is_serve_command(["python", "-m", "scenepolicy.cli", "serve"])
    assert not hc.is_serve_command(["scenepolicy", "eval", "--data", "serve"])
    assert not hc.is_serve_command(["python", "-m", "scenepolicy.service.healthcheck"])
    assert not hc.is_serve_command([])


def test_serve_argv_finds_the_lowest_serve_process(tmp_path):
    def proc(pid, *argv):
        (tmp_path / str(pid)).mkdir()
        (tmp_path / str(pid) / "cmdline").write_bytes(b"\0".join(a.encode() for a in argv) + b"\0")

    proc(1, "/bin/sh", "-c", "scenepolicy eval --port 7000")       # not the service (e.g. an overridden entrypoint)
    proc(7, "/opt/venv/bin/python", "/opt/venv/bin/scenepolicy", "serve", "--port", "9000")
    proc(12, "/opt/venv/bin/python", "/opt/venv/bin/scenepolicy", "serve", "--port", "9999")
    (tmp_path / "self").mkdir()
    (tmp_path / "3").mkdir()          # a process that exited: no cmdline
    assert hc.serve_argv(tmp_path)[-1] == "9000"
    assert hc.serve_argv(tmp_path / "missing") is None


class _Server:
    def __init__(self, status: int):
        code = status

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(code if self.path == "/readyz" else 404)
                self.end_headers()
                self.wfile.write(b'{"ready": %s}' % (b"true" if code == 200 else b"false"))

            def log_message(self, *a):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.httpd.server_address[1]
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.mark.parametrize("status, ok", [(200, True), (503, False)])
def test_main_probes_readyz_on_the_configured_port(status, ok, monkeypatch, capsys):
    server = _Server(status)
    try:
        monkeypatch.setattr(hc, "serve_argv", lambda: ["scenepolicy", "serve", "--port", str(server.port)])
        monkeypatch.setenv("SCENEPOLICY_PORT", "1")   # the flag wins over the environment
        assert hc.main() == (0 if ok else 1)
    finally:
        server.close()
    out = capsys.readouterr()
    line = (out.out if ok else out.err).strip()
    assert line.startswith("ready " if ok else "not ready ") and f":{server.port}/readyz: {status}" in line
    if not ok:
        assert '"ready": false' in line


def test_main_reports_no_answer_in_one_line(monkeypatch, capsys):
    from scenepolicy.clients.local_server import free_port

    port = free_port()
    monkeypatch.setattr(hc, "serve_argv", lambda: None)
    monkeypatch.setenv("SCENEPOLICY_PORT", str(port))
    monkeypatch.setenv("SCENEPOLICY_HEALTHCHECK_TIMEOUT_S", "1")
    assert hc.main() == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"not ready http://127.0.0.1:{port}/readyz: no answer") and "\n" not in err
