"""Print the manifest's JSON Schema, or check that a folder is a bundle the service can load.

    scenepolicy bundle schema > docs/bundle-manifest.schema.json
    scenepolicy bundle check models/default

``check`` loads the folder as the service does (manifest against the contract, every graph's
sha256) and prints one line: name, version, policy kind, precision and graphs.
"""

from __future__ import annotations

import argparse
import json

from scenepolicy.bundle.loader import load_bundle
from scenepolicy.bundle.schema import manifest_json_schema


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    sub.add_parser("schema", help="print the JSON Schema of manifest.json (docs/bundle-manifest.schema.json)")
    check = sub.add_parser("check", help="load a bundle folder as the service does and print one line about it")
    check.add_argument("bundle", metavar="DIR", help="bundle folder")


def run(args: argparse.Namespace) -> int:
    if args.action == "schema":
        print(json.dumps(manifest_json_schema(), indent=2))
        return 0
    b = load_bundle(args.bundle)
    print(f"{b.root}: bundle {b.name} {b.version} ({b.policy_kind}, {b.precision}), graphs {', '.join(b.roles)}: ok")
    return 0
