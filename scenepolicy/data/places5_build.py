"""`scenepolicy data places5`: build the places5 photo folder from its public source with git.

Fetches one commit of the photos' source repository (a clone URL or a local clone of
github.com/SilviuBR24/room-classification), splits each class folder ``dataset/train/<class>/`` by
the manifest's rule (``scenepolicy.data.places5_manifest``), copies the files byte for byte into
``OUT/train/<class>/`` and ``OUT/val/<class>/`` and checks each against the committed manifest's
sha256. It builds in a temporary folder beside OUT and renames it into place at the end, so a
failed or interrupted build leaves no half-built OUT.

Usage::

    scenepolicy data places5 --source https://github.com/SilviuBR24/room-classification
    scenepolicy data places5 --source ~/src/room-classification --out data/places5
    scenepolicy data places5 --check            # an existing OUT against the manifest

``--commit`` names another commit of a mirror: every file is still checked against the manifest,
so a mirror builds only the same photos.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from scenepolicy.data.places import LOCAL, places_from_env
from scenepolicy.data.places5_manifest import (MANIFEST, README, SOURCE_FOLDER, TRAIN_PER_CLASS, VAL_PER_CLASS, Photo,
                                               check_folder, read_manifest, source_path, split_by_path_hash)
from scenepolicy.errors import UserError

PUBLIC_SOURCE = "https://github.com/SilviuBR24/room-classification"
PINNED_COMMIT = "0eca0b20ccf85e0278dcf88f887e320ff4cfa426"
_SCP_STYLE = re.compile(r"^[\w.-]+@[\w.-]+:")  # user@host:path


def default_out() -> Path:
    """Where ``make places5`` builds: ``$PLACES5`` when set, else data/places5 in the checkout."""
    return places_from_env() or LOCAL


def build_places5(source: str, out: Path, commit: str = PINNED_COMMIT, manifest: Path = MANIFEST,
                  train: int = TRAIN_PER_CLASS, val: int = VAL_PER_CLASS) -> Counter:
    """Build ``out`` from ``commit`` of ``source``; the photos written per split."""
    out = Path(out)
    photos = read_manifest(manifest)
    if out.exists():
        raise UserError(f"{out}: already exists (remove it to build it again; --check verifies it)")
    source = _git_source(source)
    if commit != PINNED_COMMIT:
        print(f"note: commit {commit} is not the pinned {PINNED_COMMIT}; every file is still checked against "
            f"the manifest, so only a mirror of the same photos builds", file=sys.stderr)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-building-", dir=out.parent))
    try:
        repo = staging / "git"
        _git("init", "-q", "--bare", str(repo))
        print(f"places5: fetching commit {commit} of {source}", flush=True)
        _git("fetch", "-q", "--depth", "1", "--no-tags", source, commit, cwd=repo,
             what=f"{source}: git could not fetch commit {commit}",
             fix=f"give a clone URL or a local clone of {PUBLIC_SOURCE}, or --commit for a mirror at another commit")
        sha = _git("rev-parse", "--verify", "FETCH_HEAD^{commit}", cwd=repo).strip()
        labels = sorted({p.label for p in photos})
        listing = _class_files(repo, labels, f"commit {sha[:12]} of {source}")
        _check_split(photos, listing, train, val, f"commit {sha[:12]} of {source}")
        folder = staging / "places5"
        written = _copy_checked(repo, labels, photos, folder)
        shutil.copyfile(manifest, folder / "manifest.csv")
        shutil.copyfile(README, folder / "README.md")
        os.replace(folder, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return written


def _git_source(source: str) -> str:
    """A URL as given; a local path made absolute (git runs in the staging folder), or an error."""
    if not source:
        raise UserError(f"no --source given: name a clone URL or a local clone of the photos' source, "
                        f"e.g. make places5 PLACES5_SOURCE={PUBLIC_SOURCE}")
    if "://" in source or _SCP_STYLE.match(source):
        return source
    path = Path(source).expanduser()
    if not path.exists():
        raise UserError(f"{source}: no such folder (give a clone URL or a local clone of {PUBLIC_SOURCE})")
    return str(path.resolve())


def _git(*args: str, cwd: Path | None = None, what: str = "git", fix: str = "") -> str:
    env = {**os.environ, "GIT_TERMINAL_PROMPT": "0"}  # an unknown URL fails instead of asking for a password
    try:
        r = subprocess.run(["git", *args], cwd=cwd, env=env, capture_output=True, text=True)
    except FileNotFoundError:
        raise UserError("git not found on PATH: the places5 build reads the photos' source with git") from None
    if r.returncode != 0:
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        detail = next((line for line in reversed(lines) if line.startswith("fatal:")), lines[-1] if lines else "")
        raise UserError(f"{what} ({detail.removeprefix('fatal: ')})" + (f"; {fix}" if fix else ""))
    return r.stdout


def _class_files(repo: Path, labels: list[str], where: str) -> dict[str, list[str]]:
    """The files directly inside each class folder of the fetched commit."""
    files: dict[str, list[str]] = defaultdict(list)
    for entry in _git("ls-tree", "-r", "-z", "--full-tree", "FETCH_HEAD", "--", f"{SOURCE_FOLDER}/", cwd=repo).split("\0"):
        if not entry:
            continue
        meta, path = entry.split("\t", 1)
        parts = path.split("/")
        if meta.split()[1] == "blob" and len(parts) == 4 and parts[2] in labels:
            files[parts[2]].append(parts[3])
    absent = [f"{SOURCE_FOLDER}/{label}/" for label in labels if label not in files]
    if absent:
        raise UserError(f"{', '.join(absent)}: not in {where} (is it the photos' source repository?)")
    return files


def _check_split(photos: list[Photo], listing: dict[str, list[str]], train: int, val: int, where: str) -> None:
    """The split rule applied to the source gives exactly the manifest's split, or a one-line error."""
    present = {(label, f) for label, files in listing.items() for f in files}
    missing = next((p for p in photos if (p.label, p.file) not in present), None)
    if missing:
        raise UserError(f"{missing.source_path}: missing from {where} (the manifest lists it)")
    planned = split_by_path_hash(listing, train, val)
    listed = {(p.label, p.file): p.split for p in photos}
    for p in photos:
        if planned.get((p.label, p.file)) != p.split:
            raise UserError(f"{p.source_path}: the split rule puts it in {planned.get((p.label, p.file), 'neither split')}, "
                            f"the manifest in {p.split}")
    extra = next((key for key in planned if key not in listed), None)
    if extra:
        raise UserError(f"{source_path(*extra)}: the split rule puts it in {planned[extra]}, but the manifest "
                        f"does not list it")


def _copy_checked(repo: Path, labels: list[str], photos: list[Photo], folder: Path) -> Counter:
    """Copy the manifest's files out of the fetched commit (``git archive``), each checked against its
    sha256 before it is written."""
    wanted = {p.source_path: p for p in photos}
    for split, label in {(p.split, p.label) for p in photos}:
        (folder / split / label).mkdir(parents=True, exist_ok=True)
    written: Counter = Counter()
    cmd = ["git", "archive", "--format=tar", "FETCH_HEAD", "--", *(f"{SOURCE_FOLDER}/{label}/" for label in labels)]
    with subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        with tarfile.open(fileobj=proc.stdout, mode="r|") as tar:
            for member in tar:
                photo = wanted.get(member.name)
                if photo is None or not member.isfile():
                    continue
                data = tar.extractfile(member).read()
                digest = hashlib.sha256(data).hexdigest()
                if digest != photo.sha256:
                    proc.kill()
                    raise UserError(f"{photo.source_path}: sha256 {digest[:12]}... is not the manifest's "
                                    f"{photo.sha256[:12]}... (refused: not the published photo)")
                (folder / photo.folder_path).write_bytes(data)
                written[photo.split] += 1
        err = proc.stderr.read().decode(errors="replace").strip()
    if proc.returncode != 0:
        raise UserError(f"git archive failed ({err.splitlines()[-1] if err else proc.returncode})")
    if sum(written.values()) != len(photos):  # a listed file the archive did not hold
        raise UserError(f"git archive gave {sum(written.values())} of the manifest's {len(photos)} photos")
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", choices=["places5"], help="the data set to build (places5: the photos)")
    parser.add_argument("--source", default="", help=f"clone URL or local clone of the photos' source ({PUBLIC_SOURCE})")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder to build (default: $PLACES5 when set, else data/places5 in the checkout)")
    parser.add_argument("--commit", default=PINNED_COMMIT,
                        help=f"commit of the source (default: the pinned {PINNED_COMMIT}; another one for a mirror, "
                             f"still checked file by file against the manifest)")
    parser.add_argument("--check", action="store_true", help="check an existing OUT against the manifest instead of building")


def run(args: argparse.Namespace) -> int:
    out = args.out or default_out()
    t0 = time.perf_counter()
    if args.check:
        if not out.is_dir():
            raise UserError(f"{out}: no such folder (build it: make places5 PLACES5_SOURCE=URL-or-path)")
        n = check_folder(out, read_manifest())
        print(f"places5: all {n} photos in {out} match the manifest's sha256 ({time.perf_counter() - t0:.0f} s)")
        return 0
    written = build_places5(args.source, out, args.commit)
    print(f"places5: built {out}: {sum(written.values())} photos (train {written['train']}, val {written['val']}), "
          f"each matching the manifest's sha256, in {time.perf_counter() - t0:.0f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    from scenepolicy.cli import main as cli_main

    return cli_main(["data", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
