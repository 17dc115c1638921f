"""Run the HTTP service: scenepolicy serve --bundle models/default.

Every setting (service/settings.py) is a flag and a SCENEPOLICY_* environment variable, e.g.
--max-body-bytes and SCENEPOLICY_MAX_BODY_BYTES; flags win. With --workers N (N > 1) the
sessions must live in Redis (--store redis://host:6379/0): each worker is a process of its own.
API keys are off unless --api-key, --api-key-file or --keys-file is given: fine on loopback; set
keys on an edge box reachable from a network."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import types
import typing
from pathlib import Path

from scenepolicy.errors import UserError
from scenepolicy.service.settings import Settings

# A setting's flag is its name with dashes; these get another name (or a short extra one), and the
# list settings here are given one value per flag (the others, comma-separated).
FLAG_NAMES = {"api_keys": "--api-key"}
EXTRA_FLAGS = {"ttl_s": ("--ttl",)}
REPEATED = ("api_keys",)
API_KEYS_NOTE = "A flag shows in ps: prefer --api-key-file, --keys-file or SCENEPOLICY_API_KEYS"


def _settings_fields():
    return Settings.model_config.get("env_prefix", ""), Settings.model_fields


def _base_type(annotation):
    """(type, is a list) of a setting's annotation, ``X | None`` read as X."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
    if typing.get_origin(annotation) is list:
        return typing.get_args(annotation)[0], True
    return annotation, False


def _default_text(field) -> str:
    if field.default_factory is not None:
        value = field.default_factory()
    else:
        value = field.default
    if value in (None, [], ""):
        return "none"
    return str(value)


def _metavar(name: str, kind) -> str:
    if kind is int:
        return "N"
    if kind is float:
        return "SECONDS" if name.endswith("_s") else "X"
    return "PATH" if kind is Path else "TEXT"


def flag_of(name: str) -> str:
    return FLAG_NAMES.get(name, "--" + name.replace("_", "-"))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per setting, generated from the ``Settings`` fields: type, default and help (the
    field's description). Unset flags stay None, so the environment's value stands."""
    prefix, fields = _settings_fields()
    for name, field in fields.items():
        kind, is_list = _base_type(field.annotation)
        env = prefix + name.upper()
        help_ = (field.description or name.replace("_", " ")).rstrip(".")
        if is_list and name in REPEATED:
            help_ += f" (repeatable; default {_default_text(field)}; env {env} as a JSON list). {API_KEYS_NOTE}"
            kw = dict(action="append", metavar="KEY")
        elif is_list:
            help_ += f" (comma-separated; default {_default_text(field)}; env {env} as a JSON list)"
            kw = dict(type=lambda s: [p.strip() for p in s.split(",") if p.strip()], metavar="A,B")
        elif kind is bool:
            help_ += f" (default {_default_text(field)}; env {env})"
            kw = dict(action=argparse.BooleanOptionalAction)
        else:
            help_ += f" (default {_default_text(field)}; env {env})"
            kw = dict(type=kind if kind in (int, float) else str, metavar=_metavar(name, kind))
        parser.add_argument(flag_of(name), *EXTRA_FLAGS.get(name, ()), dest=name, default=None,
                            help=help_.replace("%", "%%"), **kw)
    parser.add_argument("--api-key-file", metavar="FILE",
                        help="a file with one API key per line (# comments), each allowed for every robot")


def _env_value(value) -> str:
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value))
    if isinstance(value, Path):
        return str(value)
    return str(value).lower() if isinstance(value, bool) else str(value)


def settings_from(args: argparse.Namespace):
    """The flags given -> ``SCENEPOLICY_*`` variables (so worker processes read the same
    settings), then ``Settings()``."""
    from pydantic import ValidationError

    prefix, fields = _settings_fields()
    keys = list(getattr(args, "api_keys", None) or [])
    if keys:
        logging.getLogger("scenepolicy.service").warning(
            "API keys given as --api-key flags are visible to every user of this machine (ps); "
            "use --api-key-file, --keys-file or SCENEPOLICY_API_KEYS")
    if getattr(args, "api_key_file", None):
        try:
            with open(args.api_key_file, encoding="utf-8") as f:
                keys += [ln.strip() for ln in f if ln.strip() and not ln.startswith("#")]
        except OSError as e:
            raise UserError(f"{args.api_key_file}: API key file unreadable ({e.strerror})") from None
    given = {name: getattr(args, name, None) for name in fields}
    given["api_keys"] = keys or None
    for name, value in given.items():
        if value is not None:
            os.environ[prefix + name.upper()] = _env_value(value)
    try:
        return Settings()
    except ValidationError as e:
        raise UserError("bad setting: " + "; ".join(f"{'.'.join(map(str, x['loc']))}: {x['msg']}" for x in e.errors())) from None


def _exit_cleanly_on_sigterm() -> None:
    """SIGTERM means "stop": after uvicorn drains, the process exits 0. Uvicorn raises the signal again with
    the handler it found once it has shut down; with the default action a process died of it (-15), and a
    container's PID 1 under qemu-user emulation hung there. A handler of ours turns it into ``SystemExit(0)``."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))


def run(args: argparse.Namespace) -> int:
    import uvicorn

    settings = settings_from(args)
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if settings.workers > 1 and not settings.uses_redis:
        raise UserError(f"--workers {settings.workers} needs --store redis://...: with the in-memory store each worker "
                        "would keep its own sessions")
    from scenepolicy.service import protocol
    from scenepolicy.service.app import create_app

    protocol.raise_open_files_limit()  # idle connections past the cap are closed, never refused for want of files
    limits = protocol.configure(settings)  # the cap and the backlog sized to the open-files limit
    http = "scenepolicy.service.protocol:JsonErrorH11Protocol"
    _exit_cleanly_on_sigterm()
    if settings.workers == 1:
        app = create_app(settings)  # a corrupt bundle stops here with its message (exit 2)
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level, timeout_graceful_shutdown=10,
                    http=http, backlog=limits.backlog)
        return 0
    from scenepolicy.service.runtime import Runtime

    Runtime(settings.bundle, threads=settings.threads, providers=settings.providers).warmup()  # check once before forking
    from scenepolicy.service.store import make_store

    make_store(settings).close()  # the store's start-up checks (Redis's eviction policy), once before forking
    uvicorn.run("scenepolicy.service.app:create_app", factory=True, host=settings.host, port=settings.port, workers=settings.workers,
                log_level=settings.log_level, timeout_graceful_shutdown=10, http=http, backlog=limits.backlog)
    return 0
