"""Container healthcheck: ``python -m scenepolicy.service.healthcheck`` exits 0 when the running service is
ready (``GET /readyz`` answers 200), 1 otherwise, with one line saying why.

The port and host are those the service was started with: ``--port``/``--host`` flags on the
command line of the ``scenepolicy serve`` process (``docker run IMAGE --port 9000`` appends them
to the entrypoint), else ``SCENEPOLICY_PORT``/``SCENEPOLICY_HOST``, else 8000. A wildcard host
(0.0.0.0, ::) is probed on loopback. Standard library only, so it costs a few milliseconds.
"""

from __future__ import annotations

import os
import sys
import urllib.error
import urllib.request
from pathlib import Path
from typing import Mapping, Sequence

DEFAULT_PORT = 8000
_WILDCARD = {"", "0.0.0.0", "::", "[::]"}


def _flag(argv: Sequence[str], name: str) -> str | None:
    """The last value of ``--name V`` or ``--name=V`` in argv (argparse: the last one wins)."""
    value = None
    for i, arg in enumerate(argv):
        if arg == name and i + 1 < len(argv):
            value = argv[i + 1]
        elif arg.startswith(name + "="):
            value = arg[len(name) + 1:]
    return value


def is_serve_command(argv: Sequence[str]) -> bool:
    """``scenepolicy serve ...`` (also ``python -m scenepolicy.cli serve``, a venv path, ...)."""
    for i, arg in enumerate(argv[:-1]):
        base = os.path.basename(arg)
        if (base == "scenepolicy" or arg == "scenepolicy.cli") and argv[i + 1] == "serve":
            return True
    return False


def serve_argv(proc: Path = Path("/proc")) -> list[str] | None:
    """The command line of the lowest-numbered ``scenepolicy serve`` process (PID 1 in the image;
    another PID under ``docker run --init``), or None when there is none."""
    try:
        pids = sorted(int(p.name) for p in proc.iterdir() if p.name.isdigit())
    except OSError:
        return None
    for pid in pids:
        try:
            raw = (proc / str(pid) / "cmdline").read_bytes()
        except OSError:
            continue
        argv = [a.decode("utf-8", "replace") for a in raw.split(b"\0") if a]
        if is_serve_command(argv):
            return argv
    return None


def target(argv: Sequence[str] | None, env: Mapping[str, str]) -> tuple[str, int]:
    """(host, port) to probe: flags of the serve command, then SCENEPOLICY_* variables, then defaults."""
    argv = list(argv or [])
    port_s = _flag(argv, "--port") or env.get("SCENEPOLICY_PORT") or str(DEFAULT_PORT)
    host = _flag(argv, "--host") or env.get("SCENEPOLICY_HOST") or "127.0.0.1"
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"the service's port {port_s!r} is not a number") from None
    if host in _WILDCARD or host == "localhost":
        host = "127.0.0.1"
    elif ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return host, port


def probe(host: str, port: int, timeout: float = 3.0) -> tuple[bool, str]:
    url = f"http://{host}:{port}/readyz"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            return resp.status == 200, f"{url}: {resp.status}"
    except urllib.error.HTTPError as e:  # 503: up but not ready (warming up, store unreachable)
        detail = e.read(300).decode("utf-8", "replace").strip()
        return False, f"{url}: {e.code} {detail}"
    except (urllib.error.URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        return False, f"{url}: no answer ({reason})"


def main(argv: Sequence[str] | None = None) -> int:
    timeout = float(os.environ.get("SCENEPOLICY_HEALTHCHECK_TIMEOUT_S", "3"))
    try:
        host, port = target(serve_argv(), os.environ)
    except ValueError as e:
        print(f"healthcheck: {e}", file=sys.stderr)
        return 1
    ok, detail = probe(host, port, timeout)
    print(("ready " if ok else "not ready ") + detail, file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
