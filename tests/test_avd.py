"""The AVD loader on a small folder written in the real AVD format (tests/avd_fixture.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from scenepolicy.errors import UserError
from scenepolicy.data.avd import AVDError, load_home, load_homes
from scenepolicy.data.homes import VIEWS_PER_POINT

try:
    from avd_fixture import FIELDS, fixture_cluster_id, fixture_point_xy, fixture_view_name, write_avd_folder
except ImportError:  # tests/ imported as a package
    from tests.avd_fixture import FIELDS, fixture_cluster_id, fixture_point_xy, fixture_view_name, write_avd_folder


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _edit_json(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


@pytest.fixture
def home_dir(tmp_path: Path) -> Path:
    return write_avd_folder(tmp_path, n_points=6)


def test_fixture_is_real_avd_format(home_dir: Path):
    """The fixture's .mat reads like AVD's with plain loadmat: 1xN struct array, fields in order."""
    mat = sio.loadmat(home_dir / "image_structs.mat")
    structs = mat["image_structs"]
    assert structs.shape == (1, 6 * 12)
    assert structs.dtype.names == FIELDS
    assert float(mat["scale"][0][0]) == 2.5
    first = structs[0][0]
    assert first["world_pos"].shape == (3, 1) and first["R"].shape == (3, 3)
    names = sorted(p.name for p in (home_dir / "jpg_rgb").iterdir())
    assert all(len(n) == 19 and n[:15].isdigit() and n.endswith("01.jpg") and n[0] == "0" for n in names)
    ann = json.loads((home_dir / "annotations.json").read_text())
    assert set(ann) == set(names)
    assert all(set(e) == {"bounding_boxes", "forward", "backward", "left", "right", "rotate_ccw", "rotate_cw"} for e in ann.values())
    assert any(e["bounding_boxes"] and len(e["bounding_boxes"][0]) == 6 for e in ann.values())


def test_points_views_headings_positions(home_dir: Path):
    home = load_home(home_dir)
    assert home.name == "Home_001_1" and len(home.points) == 6
    assert home.notes == []
    for p in home.points:
        assert len(p.views) == VIEWS_PER_POINT
        # views start at the heading closest to 0 degrees, not at the smallest name
        assert list(p.views) == [fixture_view_name(p.index, k) for k in range(12)]
        assert len(p.headings_deg) == 12
        for k, h in enumerate(p.headings_deg):
            assert abs(_wrap(h - 30 * k)) < 5
        x, z = fixture_point_xy(p.index, 6)
        assert math.hypot(p.position[0] - x, p.position[1] - z) < 0.03  # world_pos * scale
        assert p.cluster_id == str(fixture_cluster_id(p.index))
    # point 1's smallest image name is not its heading-0 view: the loader had to rotate the cycle
    assert min(home.points[1].views) != home.points[1].views[0]
    ann = json.loads((home_dir / "annotations.json").read_text())
    for p in home.points:
        for k in range(12):
            assert ann[p.views[k]]["rotate_cw"] == p.views[(k + 1) % 12]
    assert home.view_of[fixture_view_name(4, 7)] == (4, 7)
    assert home.image_path((2, 3)).is_file()


def test_forward_links(home_dir: Path):
    home = load_home(home_dir)
    ann = json.loads((home_dir / "annotations.json").read_text())
    expected = {
        home.view_of[n]: home.view_of[e["forward"]] for n, e in ann.items() if e["forward"]
    }
    assert home.forward == expected
    # the 3x2 grid: heading 0 moves +x (to the next column), heading 90 moves +z (next row)
    assert home.forward[(0, 0)] == (1, 0)
    assert home.forward[(1, 3)] == (4, 3)
    assert (2, 0) not in home.forward  # east edge of the grid
    assert home.forward[(2, 6)] == (1, 6)


def test_labels_by_cluster_and_declared_set(home_dir: Path):
    home = load_home(home_dir)
    assert home.labels == ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")
    assert [p.label for p in home.points] == ["kitchen", "kitchen", "living_room"] * 2
    assert home.label_of((2, 5)) == "living_room"


@pytest.mark.parametrize("labels_by", ["image", "name"])
def test_labels_by_image_names(tmp_path: Path, labels_by: str):
    home = load_home(write_avd_folder(tmp_path, n_points=6, labels_by=labels_by, declare_labels=False))
    assert [p.label for p in home.points] == ["kitchen", "kitchen", "living_room"] * 2
    assert home.labels == ("kitchen", "living_room")


def test_images_override_points_and_must_agree(home_dir: Path):
    labels = home_dir / "scene_labels.json"
    _edit_json(labels, lambda d: d.update(images={fixture_view_name(0, 4): "bathroom"}))
    assert load_home(home_dir).points[0].label == "bathroom"
    _edit_json(labels, lambda d: d["images"].update({fixture_view_name(0, 9): "bedroom"}))
    with pytest.raises(AVDError, match="disagree") as e:
        load_home(home_dir)
    assert "scene_labels.json" in str(e.value)


def test_without_image_structs(tmp_path: Path):
    home = load_home(write_avd_folder(tmp_path, n_points=4, with_mat=False))
    assert any("image_structs.mat" in n for n in home.notes)
    for p in home.points:
        assert p.views[0] == min(p.views)  # no headings: start at the smallest name
        assert p.headings_deg == () and p.position == (0.0, 0.0)
        assert p.cluster_id == min(p.views)
    assert [p.label for p in home.points] == ["kitchen", "living_room"] * 2


def test_millimetre_positions_become_metres(tmp_path: Path):
    home = load_home(write_avd_folder(tmp_path, n_points=6, scale_unit=1000.0))
    for p in home.points:
        x, z = fixture_point_xy(p.index, 6)
        assert math.hypot(p.position[0] - x, p.position[1] - z) < 0.03
    assert any("millimetres" in n for n in home.notes)


def test_struct_of_columns_layout(home_dir: Path):
    """A .mat holding one struct of per-field columns (another savemat layout) reads the same."""
    ref = load_home(home_dir)
    mat = sio.loadmat(home_dir / "image_structs.mat", squeeze_me=True, struct_as_record=False)
    rows = mat["image_structs"]
    cols = {
        "image_name": np.array([r.image_name for r in rows], dtype=object),
        "world_pos": np.stack([r.world_pos for r in rows]),  # N x 3
        "direction": np.stack([r.direction for r in rows]).T,  # 3 x N
        "cluster_id": np.array([r.cluster_id for r in rows]),
    }
    sio.savemat(home_dir / "image_structs.mat", {"image_structs": cols, "scale": 2.5})
    home = load_home(home_dir)
    assert [p.views for p in home.points] == [p.views for p in ref.points]
    assert [p.cluster_id for p in home.points] == [p.cluster_id for p in ref.points]
    assert np.allclose([p.position for p in home.points], [p.position for p in ref.points])
    assert np.allclose([p.headings_deg for p in home.points], [p.headings_deg for p in ref.points])


def test_load_homes(tmp_path: Path):
    write_avd_folder(tmp_path, n_points=4, name="Home_002_1", scene=2)
    write_avd_folder(tmp_path, n_points=4, name="Home_001_1", scene=1)
    (tmp_path / "notes").mkdir()
    homes = load_homes(tmp_path)
    assert [h.name for h in homes] == ["Home_001_1", "Home_002_1"]
    assert homes[1].points[0].views[0].startswith("00021")
    assert [h.name for h in load_homes(tmp_path / "Home_002_1")] == ["Home_002_1"]
    with pytest.raises(AVDError, match="pass one of them"):
        load_homes(tmp_path.parent)
    with pytest.raises(AVDError, match="no home folder"):
        load_homes(tmp_path / "notes")


# --------------------------------------------------------------------------- errors


def test_error_missing_folder(tmp_path: Path):
    with pytest.raises(AVDError, match="no such folder") as e:
        load_home(tmp_path / "Home_404_1")
    assert "Home_404_1" in str(e.value)
    assert isinstance(e.value, UserError)
    with pytest.raises(AVDError, match="no such folder"):
        load_homes(tmp_path / "nowhere")


def test_error_missing_jpg_rgb(home_dir: Path):
    (home_dir / "jpg_rgb").rename(home_dir / "rgb")
    with pytest.raises(AVDError, match="no jpg_rgb/"):
        load_home(home_dir)


def test_error_broken_annotations(home_dir: Path):
    ann = home_dir / "annotations.json"
    ann.write_text(ann.read_text()[:-40])
    with pytest.raises(AVDError, match=r"annotations.json: not valid JSON .*line 1"):
        load_home(home_dir)
    ann.write_text("[1, 2]")
    with pytest.raises(AVDError, match="keyed by image name"):
        load_home(home_dir)
    ann.unlink()
    with pytest.raises(AVDError, match="annotations.json: missing"):
        load_home(home_dir)


def test_error_rotation_cycle_not_12(home_dir: Path):
    short = fixture_view_name(0, 10)
    _edit_json(home_dir / "annotations.json", lambda d: d[short].update(rotate_cw=fixture_view_name(0, 0)))
    with pytest.raises(AVDError) as e:
        load_home(home_dir)
    msg = str(e.value)
    assert "has 11 views, expected 12" in msg and fixture_view_name(0, 0) in msg


def test_error_rotation_chain_open(home_dir: Path):
    _edit_json(home_dir / "annotations.json", lambda d: d[fixture_view_name(1, 5)].update(rotate_cw=""))
    with pytest.raises(AVDError, match=r"stops after \d+ view"):
        load_home(home_dir)


def test_error_referenced_image_absent(home_dir: Path):
    gone = fixture_view_name(3, 2)
    (home_dir / "jpg_rgb" / gone).unlink()
    with pytest.raises(AVDError, match="absent") as e:
        load_home(home_dir)
    assert gone in str(e.value) and "jpg_rgb" in str(e.value)
    # a move target that exists nowhere
    d = json.loads((home_dir / "annotations.json").read_text())
    d[gone]["forward"] = "000119999999901.jpg"
    (home_dir / "annotations.json").write_text(json.dumps(d))
    with pytest.raises(AVDError, match="000119999999901.jpg"):
        load_home(home_dir)


def test_error_labels_missing(home_dir: Path):
    labels = home_dir / "scene_labels.json"
    _edit_json(labels, lambda d: [d["points"].pop(str(fixture_cluster_id(p))) for p in (2, 4)])
    with pytest.raises(AVDError) as e:
        load_home(home_dir)
    msg = str(e.value)
    assert "2 of 6 scan points have no label" in msg
    assert str(fixture_cluster_id(2)) in msg and str(fixture_cluster_id(4)) in msg
    assert "docs/FORMATS.md" in msg and "scene_labels.json" in msg
    labels.unlink()
    with pytest.raises(AVDError, match="scene_labels.json: missing"):
        load_home(home_dir)


def test_error_label_not_in_declared_set(home_dir: Path):
    _edit_json(home_dir / "scene_labels.json", lambda d: d["points"].update({str(fixture_cluster_id(1)): "garage"}))
    with pytest.raises(AVDError, match="'garage', which is not in the declared 'labels'"):
        load_home(home_dir)


def test_error_label_key_matches_nothing(home_dir: Path):
    _edit_json(home_dir / "scene_labels.json", lambda d: d["points"].update({"9999": "kitchen"}))
    with pytest.raises(AVDError, match="match no scan point.*9999"):
        load_home(home_dir)


def test_error_broken_mat(home_dir: Path):
    (home_dir / "image_structs.mat").write_bytes(b"MATLAB 5.0 MAT-file garbage" * 3)
    with pytest.raises(AVDError, match="image_structs.mat"):
        load_home(home_dir)


# --------------------------------------------------------------------------- flat scene_labels.json


def _flat(home_dir: Path, entries: dict) -> None:
    (home_dir / "scene_labels.json").write_text(json.dumps(entries))


EXPECTED = ["kitchen", "kitchen", "living_room"] * 2  # write_avd_folder(n_points=6): rooms by column


def test_flat_labels_by_image_name(home_dir: Path):
    _flat(home_dir, {fixture_view_name(p, 7): EXPECTED[p] for p in range(6)})
    home = load_home(home_dir)
    assert [p.label for p in home.points] == EXPECTED
    assert home.labels == ("kitchen", "living_room")  # no declared set: the labels used


def test_flat_labels_by_cluster_id_and_mixed_keys(home_dir: Path):
    _flat(home_dir, {str(fixture_cluster_id(p)): EXPECTED[p] for p in range(6)})
    assert [p.label for p in load_home(home_dir).points] == EXPECTED
    # cluster ids and image names (with or without .jpg) in one flat file
    mixed = {str(fixture_cluster_id(p)): EXPECTED[p] for p in range(3)}
    mixed.update({fixture_view_name(p, 0)[:-4]: EXPECTED[p] for p in range(3, 6)})
    _flat(home_dir, mixed)
    assert [p.label for p in load_home(home_dir).points] == EXPECTED


def test_flat_labels_every_image_must_agree(home_dir: Path):
    entries = {fixture_view_name(p, k): EXPECTED[p] for p in range(6) for k in range(12)}
    _flat(home_dir, entries)
    assert [p.label for p in load_home(home_dir).points] == EXPECTED
    entries[fixture_view_name(0, 5)] = "bedroom"
    _flat(home_dir, entries)
    with pytest.raises(AVDError, match="disagree") as e:
        load_home(home_dir)
    assert "scene_labels.json" in str(e.value)


@pytest.mark.parametrize(
    "content, needles",
    [
        ('["kitchen", "bedroom"]', ["expected a JSON object, got list", '{"<image name>": "kitchen"', "docs/FORMATS.md"]),
        ("{}", ["empty", "docs/FORMATS.md"]),
        ('{"101": {"label": "kitchen"}}', ["key '101' has a dict value", 'label string such as "kitchen"', "docs/FORMATS.md"]),
        ('{"101": 3}', ["key '101' has a int value"]),
        ('{"labels": ["kitchen"], "101": "kitchen"}', ["mixes the structured form ('labels')", "flat entries (101)", "use one form"]),
        ('{"9999": "kitchen"}', ["match no scan point", "9999"]),
        ('{"101": ""}', ["entry '101' has label ''", "non-empty string"]),
    ],
)
def test_flat_labels_errors_name_the_file_and_the_fix(home_dir: Path, content: str, needles: list[str]):
    (home_dir / "scene_labels.json").write_text(content)
    with pytest.raises(AVDError) as e:
        load_home(home_dir)
    msg = str(e.value)
    assert str(home_dir / "scene_labels.json") in msg and "\n" not in msg, msg
    for n in needles:
        assert n in msg, msg


def test_flat_labels_missing_points_named(home_dir: Path):
    _flat(home_dir, {str(fixture_cluster_id(p)): EXPECTED[p] for p in range(4)})
    with pytest.raises(AVDError, match=r"2 of 6 scan points have no label: .*\(e\.g\. \"\d+\": \"kitchen\"\)") as e:
        load_home(home_dir)
    assert 'to "points"' not in str(e.value)  # the fix is given in the file's own (flat) form
