"""Tests of the simulated homes (sim/): determinism, the AVD layout written, links, furniture,
the CLI's errors. Homes here are tiny (64x64 px, 0.8 m grid, 3 rooms) to stay fast."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
from PIL import Image
import pytest
import scipy.io

import requires

from scenepolicy.cli import main
from scenepolicy.sim.avd_writer import STRUCT_FIELDS, image_name
from scenepolicy.sim.furnishing import REQUIRED
from scenepolicy.sim.generate import GenConfig, generate
from scenepolicy.sim.home import VIEWS, HomeConfig, build_home
from scenepolicy.sim.plan import SCENE_TYPES
from scenepolicy.sim.render import Camera, Renderer

TINY = GenConfig(home=HomeConfig(spacing=0.8, rooms=(3, 3), points=(100, 200)), camera=Camera(width=64, height=64), workers=1)


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny_home(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim")
    (home,) = generate(out, 1, seed=123, cfg=TINY, first_scene=7)
    return home


def test_same_seed_same_bytes_any_workers(tiny_home, tmp_path):
    from dataclasses import replace

    (again,) = generate(tmp_path, 1, seed=123, cfg=replace(TINY, workers=2), first_scene=7)
    assert _digest(tiny_home) == _digest(again)
    (other,) = generate(tmp_path / "b", 1, seed=124, cfg=TINY, first_scene=7)
    assert _digest(other) != _digest(tiny_home)


def test_layout_and_rotation_cycles(tiny_home):
    assert tiny_home.name == "Home_007_1"
    ann = json.loads((tiny_home / "annotations.json").read_text())
    plan = json.loads((tiny_home / "home.json").read_text())
    n = len(plan["points"])
    assert len(ann) == n * VIEWS == len(list((tiny_home / "jpg_rgb").glob("*.jpg")))
    for p in range(n):
        start = image_name(7, p, 0)
        assert start == f"00071{p * 12 + 1:08d}01.jpg" and len(start) == 19
        name, seen = start, []
        for k in range(VIEWS):
            assert name == image_name(7, p, k)
            seen.append(name)
            assert ann[ann[name]["rotate_cw"]]["rotate_ccw"] == name
            name = ann[name]["rotate_cw"]
        assert name == start and len(set(seen)) == VIEWS
    for name, a in ann.items():
        for box in a["bounding_boxes"]:
            assert len(box) == 6 and 0 <= box[0] <= box[2] < 64 and 0 <= box[1] <= box[3] < 64


def test_forward_links_geometry(tiny_home):
    ann = json.loads((tiny_home / "annotations.json").read_text())
    plan = json.loads((tiny_home / "home.json").read_text())
    pos = {image_name(7, p["index"], k): (p["position"], k, p["room"]) for p in plan["points"] for k in range(VIEWS)}
    spacing = plan["spacing"]
    offsets = {"forward": 0, "backward": 180, "left": -90, "right": 90}
    n_links, cross_room = 0, 0
    for name, a in ann.items():
        (x, z), k, room = pos[name]
        for move, off in offsets.items():
            tgt = a[move]
            if not tgt:
                continue
            n_links += 1
            (x2, z2), k2, room2 = pos[tgt]
            assert k2 == k, "a move keeps the global heading"
            d = math.hypot(x2 - x, z2 - z)
            assert 0 < d <= 1.6 * spacing + 1e-6
            bearing = math.degrees(math.atan2(z2 - z, x2 - x))
            assert abs((bearing - (30 * k + off) + 180) % 360 - 180) <= 20 + 1e-6
            cross_room += room2 != room
        # forward then backward returns (same grid, symmetric rule) when both exist
        f = a["forward"]
        if f and ann[f]["backward"]:
            assert ann[f]["backward"] == name
    assert n_links > len(ann)  # most views can move somewhere
    assert cross_room > 0, "forward moves must cross doorways"


def _seg_cross(p, q, a, b) -> bool:
    """Do segments p-q and a-b intersect (touching counts)? Scalar reference for sim.home's vectorised test."""
    def cross(o, u, v):
        return (u[0] - o[0]) * (v[1] - o[1]) - (u[1] - o[1]) * (v[0] - o[0])

    d1, d2 = cross(a, b, p), cross(a, b, q)
    d3, d4 = cross(p, q, a), cross(p, q, b)
    eps = 1e-9
    if ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)) and ((d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps)):
        return True

    def on(o, u, v):
        return abs(cross(o, u, v)) <= eps and min(o[0], u[0]) - eps <= v[0] <= max(o[0], u[0]) + eps and min(o[1], u[1]) - eps <= v[1] <= max(o[1], u[1]) + eps

    return on(a, b, p) or on(a, b, q) or on(p, q, a) or on(p, q, b)


def test_links_never_cross_walls():
    home = build_home(5, 0, HomeConfig())
    faces = [((f.x0, f.z0), (f.x1, f.z1)) for f in home.plan.faces]

    crossings = 0
    for move in ("forward", "left"):
        for p, k in zip(*np.nonzero(home.links[move] >= 0)):
            q = home.links[move][p, k]
            a, b = tuple(home.points[p]), tuple(home.points[q])
            assert not any(_seg_cross(a, b, f0, f1) for f0, f1 in faces)
            if home.point_room[p] != home.point_room[q]:
                crossings += 1
                door_ok = False
                for d in home.plan.doors:
                    if set(d.rooms) == {home.point_room[p], home.point_room[q]}:
                        door_ok = True
                assert door_ok
    assert crossings > 0
    assert 150 <= home.n_points <= max(300, 45 * len(home.plan.rooms))


def test_scene_labels_and_mat(tiny_home):
    labels = json.loads((tiny_home / "scene_labels.json").read_text())
    plan = json.loads((tiny_home / "home.json").read_text())
    assert labels["labels"] == sorted(SCENE_TYPES)
    assert set(labels["points"]) == {str(p["index"] + 1) for p in plan["points"]}
    assert all(labels["points"][str(p["index"] + 1)] == p["label"] for p in plan["points"])
    mat = scipy.io.loadmat(tiny_home / "image_structs.mat")
    s = mat["image_structs"]
    assert s.shape == (1, len(plan["points"]) * VIEWS)
    assert s.dtype.names == STRUCT_FIELDS
    assert float(mat["scale"].reshape(-1)[0]) == 1.0
    for i in (0, 5, s.shape[1] - 1):
        rec = s[0, i]
        p, k = divmod(i, VIEWS)
        d = rec["direction"].reshape(-1)
        assert abs(np.linalg.norm(d) - 1) < 1e-9 and abs(d[1]) < 1e-12
        assert abs((math.degrees(math.atan2(d[2], d[0])) - 30 * k + 180) % 360 - 180) < 1e-6
        wp = rec["world_pos"].reshape(-1)
        assert np.allclose([wp[0], wp[2]], plan["points"][p]["position"]) and abs(wp[1] - 1.3) < 1e-9
        R, t = rec["R"], rec["t"].reshape(-1)
        assert np.allclose(-R.T @ t, wp) and np.allclose(R[2], d)
        assert int(rec["cluster_id"].reshape(-1)[0]) == p + 1
        assert str(rec["image_name"].reshape(-1)[0]) == image_name(7, p, k)
    cam = (tiny_home / "cameras.txt").read_text().strip().splitlines()[-1].split()
    assert cam[2:4] == ["64", "64"] and cam[-4:] == ["0", "0", "0", "0"]


def test_every_type_gets_its_furniture():
    seen = set()
    for i in range(4):
        home = build_home(77, i, HomeConfig(spacing=0.8))
        for room in home.plan.rooms:
            kinds = {o.kind for o in home.objs if o.room == room.index}
            for alts in REQUIRED[room.type]:
                assert kinds & set(alts), (room.type, alts, kinds)
            seen.add(room.type)
        # walls/floors are drawn per home: the same scene type need not share a wall texture
    assert seen == set(SCENE_TYPES)


def test_rotate_cw_turns_right():
    """View k+1 is view k turned 30 degrees clockwise seen from above: the ray 15 degrees right
    of view k's centre is the ray 15 degrees left of view k+1's centre (same column of pixels)."""
    home = build_home(9, 0, HomeConfig())
    cam = Camera(width=96, height=96)
    r = Renderer(home.scene, cam)
    c1 = int(round(cam.width / 2 + cam.focal * math.tan(math.radians(15)) - 0.5))
    c2 = cam.width - 1 - c1
    same = other = 0.0
    for p in range(0, home.n_points, max(1, home.n_points // 8)):
        x, z = home.points[p]
        for k in (0, 4, 7):
            a = r.render(x, z, 30.0 * k).rgb.astype(float)
            b = r.render(x, z, 30.0 * (k + 1)).rgb.astype(float)
            same += np.abs(a[:, c1] - b[:, c2]).mean()
            other += np.abs(a[:, c2] - b[:, c1]).mean()
    assert same < 0.5 * other


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--homes", "1", "--photo-panels", "1.5"], "--photo-panels"),
        (["--homes", "1", "--photo-panels", "0.3"], "--photos"),
        (["--homes", "1", "--photos", "/nonexistent/photos"], "folder not found"),
        (["--homes", "0"], "--homes"),
        (["--homes", "1", "--size", "8"], "--size"),
        (["--split", "default", "--homes", "3"], "--homes"),
    ],
)
def test_cli_errors(argv, needle, tmp_path, capsys):
    rc = main(["sim", "generate", "--out", str(tmp_path / "o"), *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1


def test_default_split_without_photos_names_make_places5(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PLACES5", str(tmp_path / "no-photos"))
    rc = main(["sim", "generate", "--split", "default", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "make places5" in err and str(tmp_path / "no-photos") in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_cli_photo_folder_without_classes(tmp_path, capsys):
    (tmp_path / "photos" / "kitchen").mkdir(parents=True)
    rc = main(["sim", "generate", "--out", str(tmp_path / "o"), "--homes", "1", "--photos", str(tmp_path / "photos"), "--photo-panels", "0.5"])
    assert rc == 2 and "bathroom" in capsys.readouterr().err


def test_photo_panels_show_photos(tmp_path):
    from PIL import Image

    for i, t in enumerate(SCENE_TYPES):
        (tmp_path / "ph" / t).mkdir(parents=True)
        Image.new("RGB", (40, 30), (255, 0, 40 * i)).save(tmp_path / "ph" / t / "a.jpg")
    cfg = HomeConfig(spacing=0.8, rooms=(3, 3), photo_panels=1.0, photos=str(tmp_path / "ph"))
    home = build_home(123, 0, cfg)
    plain = build_home(123, 0, HomeConfig(spacing=0.8, rooms=(3, 3)))
    assert home.panels and not plain.panels
    assert np.array_equal(home.points, plain.points)  # panels do not change the layout
    r = Renderer(home.scene, Camera(width=64, height=64))
    red = 0
    for p in range(0, home.n_points, 4):
        for k in range(0, VIEWS, 2):
            img = r.render(*home.points[p], 30.0 * k).rgb.astype(int)
            red += int(((img[..., 0] > 150) & (img[..., 1] < 60)).sum())
    assert red > 0


def test_contact_sheets(tiny_home, tmp_path):
    assert main(["sim", "contact-sheet", str(tiny_home), "--point", "1", "--out", str(tmp_path / "p.png")]) == 0
    assert main(["sim", "contact-sheet", str(tiny_home), "--showcase", "--out", str(tmp_path / "s.png")]) == 0
    from PIL import Image

    assert Image.open(tmp_path / "p.png").size[0] > 6 * 160
    assert main(["sim", "contact-sheet", str(tiny_home), "--point", "9999", "--out", str(tmp_path / "x.png")]) == 2


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_contact_sheet_of_a_corrupt_jpeg_is_a_one_line_error(tiny_home, tmp_path, capsys, damage):
    import shutil

    home = tmp_path / tiny_home.name
    shutil.copytree(tiny_home, home)
    first = sorted((home / "jpg_rgb").iterdir())[0]
    data = first.read_bytes()
    first.write_bytes(b"not a jpeg" if damage == "garbage" else data[: len(data) // 3])
    assert main(["sim", "contact-sheet", str(home), "--point", "0", "--out", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("scenepolicy sim: ") and str(first) in err and "cannot read this image" in err


def test_contact_sheet_captions_fit_their_tiles(tiny_home, tmp_path):
    """Captions wrap inside the tile (no text cut at the tile's edge) and the tiles grow to hold them."""
    from PIL import ImageFont

    from scenepolicy.sim.contact_sheet import _font, _wrap

    f = _font(10)
    lines = _wrap("Home_007_1 point\u00a0123, view\u00a011\nliving_room (sees\u00a0dining_room)", f, 64 - 8)
    assert len(lines) >= 3 and all(f.getlength(ln) <= 56 for ln in lines)
    assert "view 11" in lines or any(ln.endswith("view 11") for ln in lines)
    assert isinstance(f, (ImageFont.FreeTypeFont, ImageFont.ImageFont))
    assert main(["sim", "contact-sheet", str(tiny_home), "--showcase", "--tile", "64", "--out", str(tmp_path / "s.png")]) == 0


def test_loader_reads_generated_home(tiny_home):
    avd = requires.module("scenepolicy.data.avd", "pip install -e '.[replay]' (scipy)")
    home = avd.load_home(tiny_home)
    plan = json.loads((tiny_home / "home.json").read_text())
    assert len(home.points) == len(plan["points"])
    for p, sp in zip(plan["points"], home.points):
        assert sp.label == p["label"]
        assert np.allclose(sp.position, p["position"])
        assert sp.views[0] == image_name(7, p["index"], 0)
    ann = json.loads((tiny_home / "annotations.json").read_text())
    n_fwd = sum(1 for a in ann.values() if a["forward"])
    assert len(home.forward) == n_fwd



def _photo_tree(root: Path, name: str) -> Path:
    from PIL import Image

    for t in SCENE_TYPES:
        (root / t).mkdir(parents=True)
        Image.new("RGB", (40, 30), (200, 30, 30)).save(root / t / name)
    return root


def test_split_hangs_each_part_its_own_photo_pool(tmp_path):
    from dataclasses import replace

    from scenepolicy.errors import UserError
    from scenepolicy.sim.generate import SplitPart, generate_split

    _photo_tree(tmp_path / "ph" / "train", "from_train.jpg")
    _photo_tree(tmp_path / "ph" / "val", "from_val.jpg")
    split = (SplitPart("train", 5, 1, 1, "train"), SplitPart("test", 15, 1, 2, "val"))  # seeds with all five types
    cfg = replace(TINY, home=replace(TINY.home, rooms=(5, 5), photo_panels=1.0))
    try:
        parts = generate_split(tmp_path / "out", cfg, split, photo_root=tmp_path / "ph")
    except UserError as e:  # these seeds drew homes without some scene type: the split check, not this test
        pytest.fail(f"pick other seeds for this test: {e}")
    for name, pool in (("train", "train"), ("test", "val")):
        (home,) = parts[name]
        meta = json.loads((home / "home.json").read_text())
        sources = {pn["photo"].split("/")[-1] for pn in meta["photo_panels"]}
        assert sources == {f"from_{pool}.jpg"}


def test_split_photo_root_needs_train_and_val(tmp_path, capsys):
    _photo_tree(tmp_path / "ph" / "train", "a.jpg")
    rc = main(["sim", "generate", "--split", "default", "--out", str(tmp_path / "o"), "--photos", str(tmp_path / "ph")])
    err = capsys.readouterr().err
    assert rc == 2 and "val" in err and "missing" in err


def test_photo_panel_density_drawn_per_home_keeps_layouts(tmp_path):
    """--photo-panels MIN-MAX: each home draws its own share of panelled faces; the layout does not move."""
    from scenepolicy.sim.home import HomeConfig, build_home, panel_density

    ph = tmp_path / "ph"
    for lab in ("bathroom", "bedroom", "dining_room", "kitchen", "living_room"):
        (ph / lab).mkdir(parents=True)
        Image.new("RGB", (32, 24), (40, 90, 160)).save(ph / lab / "a.jpg")
    ranged = HomeConfig(spacing=0.8, rooms=(3, 3), photo_panels_range=(0.2, 0.9), photos=str(ph))
    draws = [panel_density(7, i, ranged) for i in range(6)]
    assert all(0.2 <= d <= 0.9 for d in draws) and len(set(draws)) == 6
    full = build_home(7, 0, HomeConfig(spacing=0.8, rooms=(3, 3), photo_panels=1.0, photos=str(ph)))
    part = build_home(7, 0, ranged)
    assert np.array_equal(full.points, part.points) and len(part.panels) < len(full.panels)
