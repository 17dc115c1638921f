"""``scenepolicy --version``: the versions a bug report or a client needs, one per line: the
package, the HTTP API (``info.version`` of the service's OpenAPI schema) and the bundle that
``scenepolicy serve`` would serve (models/default under the working folder, or ``--bundle``'s)."""

from __future__ import annotations

import argparse
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from scenepolicy.errors import UserError

DEFAULT_BUNDLE = "models/default"  # as `scenepolicy serve`'s --bundle (service.settings.Settings.bundle)


def package_line() -> str:
    try:
        return f"scenepolicy {version('scenepolicy')}"
    except PackageNotFoundError:
        return "scenepolicy (not installed as a package)"


def api_line() -> str:
    try:
        from scenepolicy.service.schemas import API_VERSION
    except ImportError:  # an install without the service's folder
        return "HTTP API: not installed"
    return f"HTTP API {API_VERSION}"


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
    return [package_line(), api_line(), bundle_line(args.bundle)]
