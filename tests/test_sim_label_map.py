"""Homes for any label set: `sim generate --label-map` builds the room types it names (types may
share a label, left-out types are never built, unknown types get generic furniture) and labels
every scan point with its type's label."""

from __future__ import annotations

import json

import pytest

from scenepolicy.cli import main
from scenepolicy.errors import UserError
from scenepolicy.sim.furnishing import FURNISHING
from scenepolicy.sim.home import HomeConfig, build_home
from scenepolicy.sim.label_map import DEFAULT_MAP, parse_label_map

SMALL = dict(spacing=0.8, rooms=(4, 4), points=(40, 200))


def test_parse_pairs_and_json(tmp_path):
    m = parse_label_map("bathroom=bathroom, office=work,lab=work")
    assert m.types == ("bathroom", "office", "lab") and m.labels == ("bathroom", "work")
    f = tmp_path / "map.json"
    f.write_text(json.dumps({"kitchen": "kitchen", "shop": "retail"}))
    assert parse_label_map(str(f)).as_dict() == {"kitchen": "kitchen", "shop": "retail"}
    assert DEFAULT_MAP.is_default and not m.is_default


@pytest.mark.parametrize("text, needle", [
    ("bathroom", "is not TYPE=LABEL"),
    ("bathroom=Bath Room", "must be 1-64 characters"),
    ("office=unknown", "reserved"),
    ("office=a,office=b", "given twice"),
    ("", "no room types"),
    ("missing.json", "file not found"),
])
def test_bad_maps_are_one_line_errors(text, needle):
    with pytest.raises(UserError, match=needle):
        parse_label_map(text)


def test_left_out_types_are_never_built_and_labels_follow_the_map():
    m = parse_label_map("bathroom=bathroom,kitchen=kitchen,bedroom=sleep,office=sleep")
    for index in range(3):
        home = build_home(7, index, HomeConfig(label_map=m.pairs, **SMALL))
        types = {r.type for r in home.plan.rooms}
        assert types <= set(m.types) and len(types) == 4  # four rooms, four types: each once
        assert {home.label(p) for p in range(home.n_points)} == {"bathroom", "kitchen", "sleep"}
        assert home.labels == ("bathroom", "kitchen", "sleep")


def test_a_type_without_rules_gets_generic_furniture():
    assert "office" not in FURNISHING
    home = build_home(3, 0, HomeConfig(label_map=parse_label_map("office=office,bathroom=bathroom").pairs, **SMALL))
    office = [r.index for r in home.plan.rooms if r.type == "office"]
    kinds = {o.kind for o in home.objs if o.room in office}
    assert office and kinds & {"table", "bookshelf", "plant"}
    assert not kinds & {"bed", "toilet", "stove", "sofa"}


def test_default_map_builds_the_same_home_as_no_map():
    a = build_home(11, 0, HomeConfig(**SMALL))
    b = build_home(11, 0, HomeConfig(label_map=None, **SMALL))
    assert [r.type for r in a.plan.rooms] == [r.type for r in b.plan.rooms]
    assert (a.points == b.points).all()


def test_cli_writes_the_label_set_and_refuses_missing_photo_folders(tmp_path, capsys):
    photos = tmp_path / "photos"
    for lab in ("bathroom", "work"):
        (photos / lab).mkdir(parents=True)
    from PIL import Image

    Image.new("RGB", (32, 32), (200, 10, 10)).save(photos / "bathroom" / "a.jpg")
    argv = ["sim", "generate", "--homes", "1", "--seed", "2", "--out", str(tmp_path / "h"), "--size", "32",
            "--spacing", "0.8", "--rooms", "3", "--points", "40-200", "--workers", "1",
            "--label-map", "bathroom=bathroom,office=work,lab=work", "--photos", str(photos), "--photo-panels", "0.5"]
    assert main(argv) == 2  # a user error
    assert "no photos (jpg/png) in sub-folder(s) work" in capsys.readouterr().err
    Image.new("RGB", (32, 32), (10, 200, 10)).save(photos / "work" / "b.jpg")
    assert main(argv) == 0
    labels = json.loads(next((tmp_path / "h").glob("Home_*/scene_labels.json")).read_text())
    assert labels["labels"] == ["bathroom", "work"] and set(labels["points"].values()) <= {"bathroom", "work"}
