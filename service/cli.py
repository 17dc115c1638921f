"""Run the HTTP service: ``scenepolicy serve --bundle models/default``.

Every flag also reads a ``SCENEPOLICY_*`` environment variable (flags win). With
``--workers N`` (N > 1) the sessions must live in Redis (``--store redis://host:6379/0``):
each worker is a process of its own. API keys are off unless ``--api-key``/``--keys-file``
is given; that is fine on loopback, set keys on an edge box reachable from a network."""

from __future__ import annotations

import argparse
import json
import logging
import os

from scenepolicy.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bundle", help="bundle folder (default models/default; env SCENEPOLICY_BUNDLE)")
    parser.add_argument("--host", help="listen address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (default 8000)")
    parser.add_argument("--workers", type=int, help="worker processes (more than 1 needs --store redis://...)")
    parser.add_argument("--store", help="'memory' (default) or redis://host:port/db")
    parser.add_argument("--threads", type=int, help="ONNX Runtime intra-op threads per graph (default 1)")
    parser.add_argument("--api-key", action="append", dest="api_keys", metavar="KEY",
                        help="an API key allowed for every robot (repeatable; at least 8 characters). A flag shows in "
                             "`ps`: prefer --api-key-file, --keys-file or SCENEPOLICY_API_KEYS")
    parser.add_argument("--api-key-file", metavar="FILE",
                        help="a file with one API key per line, each allowed for every robot")
    parser.add_argument("--keys-file", help="JSON file {key: [robot ids or patterns] | '*'}")
    parser.add_argument("--ttl", type=float, dest="ttl_s", help="idle session TTL in seconds (default 3600)")
    parser.add_argument("--max-sessions", type=int, help="live sessions before new robots get 503 (default 10000)")
    parser.add_argument("--providers", help="comma-separated ONNX Runtime execution providers, in order")
    parser.add_argument("--log-level", help="debug, info (default), warning")


_ENV = {"bundle": "BUNDLE", "host": "HOST", "port": "PORT", "workers": "WORKERS", "store": "STORE", "threads": "THREADS",
        "keys_file": "KEYS_FILE", "ttl_s": "TTL_S", "max_sessions": "MAX_SESSIONS", "log_level": "LOG_LEVEL"}


def run(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from scenepolicy.service.settings import Settings

    for attr, env in _ENV.items():  # flags -> env, so worker processes read the same settings
        v = getattr(args, attr, None)
        if v is not None:
            os.environ["SCENEPOLICY_" + env] = str(v)
    keys = list(args.api_keys or [])
    if args.api_keys:
        logging.getLogger("scenepolicy.service").warning(
            "API keys given as --api-key flags are visible to every user of this machine (ps); "
            "use --api-key-file, --keys-file or SCENEPOLICY_API_KEYS")
    if getattr(args, "api_key_file", None):
        try:
            keys += [ln.strip() for ln in open(args.api_key_file, encoding="utf-8") if ln.strip() and not ln.startswith("#")]
        except OSError as e:
            raise UserError(f"{args.api_key_file}: API key file unreadable ({e.strerror})") from None
    if keys:
        os.environ["SCENEPOLICY_API_KEYS"] = json.dumps(keys)
    if args.providers:
        os.environ["SCENEPOLICY_PROVIDERS"] = json.dumps([p.strip() for p in args.providers.split(",") if p.strip()])
    try:
        settings = Settings()
    except ValidationError as e:
        raise UserError("bad setting: " + "; ".join(f"{'.'.join(map(str, x['loc']))}: {x['msg']}" for x in e.errors())) from None
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if settings.workers > 1 and not settings.uses_redis:
        raise UserError(f"--workers {settings.workers} needs --store redis://...: with the in-memory store each worker "
                        "would keep its own sessions")
    from scenepolicy.service.app import create_app

    if settings.workers == 1:
        app = create_app(settings)  # a corrupt bundle stops here with its message (exit 2)
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level, timeout_graceful_shutdown=10,
                    http="scenepolicy.service.protocol:JsonErrorH11Protocol")
        return 0
    from scenepolicy.service.runtime import Runtime

    Runtime(settings.bundle, threads=settings.threads, providers=settings.providers).warmup()  # check once before forking
    uvicorn.run("scenepolicy.service.app:create_app", factory=True, host=settings.host, port=settings.port, workers=settings.workers,
                log_level=settings.log_level, timeout_graceful_shutdown=10, http="scenepolicy.service.protocol:JsonErrorH11Protocol")
    return 0
