"""The places5 builder on a small git repository in the source layout (dataset/train/<class>/),
made here with a manifest of its own; and the committed manifest against the split rule."""

from __future__ import annotations

import csv
import hashlib
import re
import subprocess
from collections import Counter, defaultdict

import pytest

from scenepolicy.cli import main
from scenepolicy.data.places5_build import build_places5
from scenepolicy.data.places5_manifest import MANIFEST, check_folder, read_manifest
from scenepolicy.errors import UserError

LABELS = ("bathroom", "kitchen")
PER_CLASS, TRAIN, VAL = 12, 9, 1  # two files of each class fall past the split


def git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                          check=True, capture_output=True, text=True).stdout.strip()


def jpeg_like(label: str, i: int) -> bytes:
    return b"\xff\xd8\xff\xe0" + f"{label}-{i}".encode() * 7 + b"\xff\xd9"


@pytest.fixture
def source(tmp_path):
    """A source repository: its first commit, and the manifest of that commit's split."""
    repo = tmp_path / "source"
    for label in LABELS:
        (repo / "dataset" / "train" / label).mkdir(parents=True)
        for i in range(PER_CLASS):
            (repo / "dataset" / "train" / label / f"{i:08d}.jpg").write_bytes(jpeg_like(label, i))
    (repo / "DS" / "train" / "attic").mkdir(parents=True)  # other folders of the repository are not read
    (repo / "DS" / "train" / "attic" / "a.jpg").write_bytes(b"other")
    git(tmp_path, "init", "-q", str(repo))
    git(repo, "add", ".")
    git(repo, "commit", "-q", "-m", "photos")
    expected = {}
    for label in LABELS:  # the rule, written out: order by the sha256 of the repository path
        files = sorted((repo / "dataset" / "train" / label).iterdir(),
                       key=lambda p: hashlib.sha256(f"dataset/train/{label}/{p.name}".encode()).hexdigest())
        expected.update({(label, p.name): "train" for p in files[:TRAIN]})
        expected.update({(label, p.name): "val" for p in files[TRAIN:TRAIN + VAL]})
    manifest = tmp_path / "manifest.csv"
    with open(manifest, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["split", "class", "file", "sha256"])
        for (label, name), split in expected.items():
            data = (repo / "dataset" / "train" / label / name).read_bytes()
            w.writerow([split, label, name, hashlib.sha256(data).hexdigest()])
    return repo, git(repo, "rev-parse", "HEAD"), manifest, expected


def build(src: str, out, commit, manifest):
    return build_places5(src, out, commit=commit, manifest=manifest, train=TRAIN, val=VAL)


def test_builds_the_split_byte_for_byte(source, tmp_path, capsys):
    repo, commit, manifest, expected = source
    out = tmp_path / "built" / "places5"
    written = build(str(repo), out, commit, manifest)
    assert written == Counter(train=TRAIN * len(LABELS), val=VAL * len(LABELS))
    found = {(p.parent.name, p.name): p.parent.parent.name for p in out.glob("*/*/*.jpg")}
    assert found == expected
    for (label, name), split in expected.items():
        assert (out / split / label / name).read_bytes() == (repo / "dataset" / "train" / label / name).read_bytes()
    assert (out / "manifest.csv").read_bytes() == manifest.read_bytes()
    assert (out / "README.md").read_text().startswith("# places5")
    assert [p.name for p in (tmp_path / "built").iterdir()] == ["places5"]  # no staging folder left
    assert "note:" in capsys.readouterr().err  # a commit other than the pinned one is said so


def test_the_named_commit_is_the_one_built(source, tmp_path):
    repo, commit, manifest, expected = source
    changed = next(key for key, split in expected.items() if split == "val")
    (repo / "dataset" / "train" / changed[0] / changed[1]).write_bytes(b"\xff\xd8 not the published photo")
    git(repo, "commit", "-q", "-am", "one photo changed")
    out = tmp_path / "at-first-commit"
    build(f"file://{repo}", out, commit, manifest)  # a URL: fetched like a remote
    assert (out / "val" / changed[0] / changed[1]).read_bytes() == jpeg_like(changed[0], int(changed[1][:8]))


def test_a_file_whose_hash_is_wrong_is_refused_and_nothing_is_left(source, tmp_path):
    repo, _, manifest, expected = source
    label, name = next(key for key, split in expected.items() if split == "train")
    (repo / "dataset" / "train" / label / name).write_bytes(b"\xff\xd8 not the published photo")
    git(repo, "commit", "-q", "-am", "one photo changed")
    out = tmp_path / "built" / "places5"
    with pytest.raises(UserError, match=f"^dataset/train/{label}/{name}: sha256 .* is not the manifest's") as e:
        build(str(repo), out, "HEAD", manifest)
    assert "\n" not in str(e.value)
    assert list((tmp_path / "built").iterdir()) == []


def test_a_missing_file_is_refused_by_name(source, tmp_path):
    repo, _, manifest, expected = source
    label, name = next(iter(expected))
    git(repo, "rm", "-q", f"dataset/train/{label}/{name}")
    git(repo, "commit", "-q", "-m", "one photo removed")
    with pytest.raises(UserError, match=f"^dataset/train/{label}/{name}: missing from commit "):
        build(str(repo), tmp_path / "out", "HEAD", manifest)
    assert not (tmp_path / "out").exists()


def test_a_manifest_that_disagrees_with_the_split_rule_is_refused(source, tmp_path):
    repo, commit, manifest, expected = source
    rows = list(csv.reader(open(manifest)))
    first_train = next(i for i, r in enumerate(rows) if r[0] == "train")
    first_val = next(i for i, r in enumerate(rows) if r[0] == "val" and r[1] == rows[first_train][1])
    rows[first_train][0], rows[first_val][0] = "val", "train"
    with open(manifest, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    with pytest.raises(UserError, match=f"{rows[first_train][2]}: the split rule puts it in train, the manifest in val"):
        build(str(repo), tmp_path / "out", commit, manifest)


def test_a_missing_commit_is_a_clear_error(source, tmp_path):
    repo, _, manifest, _ = source
    with pytest.raises(UserError, match=f"^{re.escape(str(repo))}: git could not fetch commit 0{{40}} .*--commit") as e:
        build(str(repo), tmp_path / "out", "0" * 40, manifest)
    assert "\n" not in str(e.value)


def test_an_existing_folder_is_not_overwritten(source, tmp_path):
    repo, commit, manifest, _ = source
    out = tmp_path / "places5"
    (out / "train").mkdir(parents=True)
    with pytest.raises(UserError, match="already exists"):
        build(str(repo), out, commit, manifest)
    assert [p.name for p in out.iterdir()] == ["train"]


def test_a_built_folder_is_checked_file_by_file(source, tmp_path):
    repo, commit, manifest, expected = source
    out = tmp_path / "places5"
    build(str(repo), out, commit, manifest)
    photos = read_manifest(manifest)
    assert check_folder(out, photos) == len(expected)
    first, second = photos[0], photos[1]
    (out / first.folder_path).write_bytes(b"changed")
    with pytest.raises(UserError, match=f"{re.escape(first.folder_path)}: sha256 .* is not the manifest's"):
        check_folder(out, photos)
    (out / first.folder_path).unlink()
    with pytest.raises(UserError, match=f"{re.escape(first.folder_path)}: missing"):
        check_folder(out, photos)
    assert check_folder(out, [second]) == 1


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["data", "places5", "--source", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nowhere: no such folder" in err
    assert main(["data", "places5", "--out", str(tmp_path / "o")]) == 2
    assert "PLACES5_SOURCE=" in capsys.readouterr().err
    assert main(["data", "places5", "--check", "--out", str(tmp_path / "o")]) == 2
    assert "make places5" in capsys.readouterr().err


def test_the_committed_manifest_follows_the_split_rule():
    photos = read_manifest(MANIFEST)
    by_label = defaultdict(list)
    for p in photos:
        by_label[p.label].append(p)
    assert sorted(by_label) == ["bathroom", "bedroom", "dining_room", "kitchen", "living_room"]
    for label, rows in by_label.items():
        ordered = sorted(rows, key=lambda p: hashlib.sha256(f"dataset/train/{label}/{p.file}".encode()).hexdigest())
        assert [p.split for p in ordered] == ["train"] * 1800 + ["val"] * 200, label
    assert len({(p.label, p.file) for p in photos}) == len(photos) == 10_000
