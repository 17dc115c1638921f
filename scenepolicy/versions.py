"""``scenepolicy --version``: the versions a bug report or a client needs, one per line: the
package, the HTTP API (``info.version`` of the service's OpenAPI schema) and the bundle that
``scenepolicy serve`` would serve (models/default under the working folder, or ``--bundle``'s)."""

from __future__ import annotations

import argparse
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from scenepolicy.errors import UserError

# The HTTP API's own version (Semantic Versioning): the OpenAPI schema's info.version, which clients
# generated from the schema and the SDK check against. It moves with the contract, never with the
# bundle (whose version /readyz, every answer's `bundle` and the schema's info.x-bundle-version give).
# It lives in the core, so that `--version` needs no part of the service (service.app reads it here).
# - MAJOR: a change that breaks a client written for the previous version: a route, field, parameter
#   or error code removed or renamed, a type or a meaning changed, a request field newly required.
#   The routes' prefix follows it (/v1/... while MAJOR is 1).
# - MINOR: additions an existing client may ignore: a route, an optional request field, an answer
#   field, an error code for a case that used to be answered otherwise.
# - PATCH: the schema's text only: descriptions, examples, summaries.
API_VERSION = "1.0.0"

DEFAULT_BUNDLE = "models/default"  # as `scenepolicy serve`'s --bundle (service.settings.Settings.bundle)


def package_line() -> str:
    try:
        return f"scenepolicy {version('scenepolicy')}"
    except PackageNotFoundError:
        return "scenepolicy (not installed as a package)"


def bundle_line(bundle: str | Path) -> str:
    from scenepolicy.bundle import read_manifest

    try:
        manifest = read_manifest(bundle)
    except UserError as e:
        return f"bundle: none readable at {bundle} ({e})"
    return f"bundle {manifest.name} {manifest.version} ({bundle})"


def version_lines(argv: list[str]) -> list[str]:
    """The lines of ``scenepolicy --version [--bundle DIR]`` (``argv`` after the flag)."""
    parser = argparse.ArgumentParser(prog="scenepolicy --version", add_help=False, exit_on_error=False)
    parser.add_argument("--bundle", default=DEFAULT_BUNDLE)
    try:
        args, rest = parser.parse_known_args(argv)
    except argparse.ArgumentError as e:
        raise UserError(str(e)) from None
    if rest:
        raise UserError(f"unexpected {' '.join(rest)} (it takes only --bundle DIR)")
    return [package_line(), f"HTTP API {API_VERSION}", bundle_line(args.bundle)]
