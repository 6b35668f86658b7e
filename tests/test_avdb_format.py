from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from aod_lerobot.avdb import MOVES, AVDBFormatError, find_scans, load_scene
from aod_lerobot.avdb.instances import AVDB_INSTANCES, read_instance_map
from aod_lerobot.avdb.names import depth_name, parse_image_name
from aod_lerobot.avdb.scene import difficulty_of
from aod_lerobot.avdb.writer import ImageRecord, ScanWriter


def _tiny_scan(root: Path, name: str = "Home_009_1") -> Path:
    """Two positions x four headings, written by hand through the writer."""
    recs = []
    names = [f"00091{idx:06d}0101.jpg" for idx in range(1, 9)]
    for p in range(2):
        for k in range(4):
            i = p * 4 + k
            ptr = {"rotate_ccw": names[p * 4 + (k + 1) % 4], "rotate_cw": names[p * 4 + (k - 1) % 4]}
            if k == 0:
                ptr["forward" if p == 0 else "backward"] = names[(1 - p) * 4]
            boxes = [[10, 5, 40, 30, 12, difficulty_of(30, 25)]] if i == 0 else []
            recs.append(ImageRecord(names[i], 0.3 * p, 0.0, k * math.pi / 2, 1.0, boxes, ptr))
    w = ScanWriter(root, name)
    rgb = np.zeros((60, 80, 3), np.uint8)
    depth = np.full((60, 80), 1500, np.uint16)
    for r in recs:
        w.write_pixels(r.name, rgb, depth)
        w.add(r)
    return w.close(["hunts_sauce"])


def test_image_names() -> None:
    n = parse_image_name("000120001620101.jpg")
    assert (n.scene_type, n.scene_number, n.scan, n.index, n.camera, n.image_type) == (0, 1, 2, 162, 1, 1)
    assert str(n) == "000120001620101.jpg"
    assert depth_name("000120001620101.jpg") == "000120001620103.png"


def test_round_trip(tmp_path: Path) -> None:
    scan = _tiny_scan(tmp_path)
    s = load_scene(scan)
    assert len(s) == 8 and s.n_positions == 2 and s.n_rotations == 4
    assert math.isclose(s.translation_step, 0.3, rel_tol=1e-6)
    assert math.isclose(s.rotation_step, math.pi / 2, rel_tol=1e-6)
    np.testing.assert_allclose(s.poses[4], [0.3, 0.0, 0.0], atol=1e-9)
    assert s.boxes[0][0].as_list() == [10, 5, 40, 30, 12, 5]
    assert difficulty_of(301, 101) == 1 and difficulty_of(101, 301) == 1 and difficulty_of(301, 99) == 2 and difficulty_of(60, 40, scale=0.5) == 3
    assert s.present_instances == ["hunts_sauce"]
    assert s.stn.number_of_edges() == int((s.pointers >= 0).sum()) == 8 * 2 + 2
    assert s.stn.edges[s.image_names[0], s.image_names[4]]["action"] == "forward"
    assert read_instance_map(tmp_path / "instance_id_map.txt") == AVDB_INSTANCES
    assert s.depth(s.image_names[0])[0, 0] == 1500
    assert s.rgb(s.image_names[0]).shape == (60, 80, 3)
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no temporary folder left


def test_synthetic_round_trip_matches_generator(synth_root: Path) -> None:
    from aod_lerobot.avdb.synth.generate import LAYOUT_FILE, SynthConfig, build_pointers, robot_grid
    from aod_lerobot.avdb.synth.layout import HomeLayout

    scan = synth_root / "Home_001_1"
    s = load_scene(scan)
    meta = json.loads((scan / LAYOUT_FILE).read_text())
    cfg = SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["config"].items()})
    layout = HomeLayout.from_json(meta["layout"])
    grid = robot_grid(layout, cfg)
    ptr = build_pointers(layout, grid, cfg)
    R = cfg.rotations
    assert len(s) == len(grid.xy) * R
    np.testing.assert_allclose(s.poses[::R, :2], grid.xy, atol=1e-6)
    np.testing.assert_allclose(np.cos(s.poses[:R, 2]), np.cos(2 * np.pi * np.arange(R) / R), atol=1e-9)
    np.testing.assert_array_equal(s.pointers, ptr.reshape(-1, len(MOVES)))
    assert not s.mirrored


def test_pointer_consistency(synth_root: Path, synth_root8: Path) -> None:
    for scan in find_scans([synth_root, synth_root8]):
        s = load_scene(scan)
        P = s.pointers
        f, b, left, right, ccw, cw = (MOVES.index(m) for m in MOVES)
        idx = np.arange(len(s))
        np.testing.assert_array_equal(P[P[:, ccw], cw], idx)
        np.testing.assert_array_equal(P[P[:, cw], ccw], idx)
        for a, o in ((f, b), (b, f), (left, right), (right, left)):
            has = P[:, a] >= 0
            back = P[P[has, a], o]
            ok = back >= 0
            assert ok.mean() > 0.95, scan  # the opposite move exists wherever the segment is free both ways
            np.testing.assert_array_equal(back[ok], idx[has][ok])
        # Translations keep the heading; rotations keep the position.
        has = P[:, f] >= 0
        np.testing.assert_allclose(np.cos(s.poses[P[has, f], 2] - s.poses[has, 2]), 1, atol=1e-9)
        np.testing.assert_allclose(s.poses[P[:, ccw], :2], s.poses[:, :2], atol=1e-9)


def test_both_rotation_counts(synth_root: Path, synth_root8: Path) -> None:
    s12 = load_scene(synth_root / "Home_001_1")
    s8 = load_scene(synth_root8 / "Home_003_1")
    assert s12.n_rotations == 12 and math.isclose(math.degrees(s12.rotation_step), 30, abs_tol=1e-6)
    assert s8.n_rotations == 8 and math.isclose(math.degrees(s8.rotation_step), 45, abs_tol=1e-6)
    # With 8 headings every translation is a grid step (0.3 m) or its diagonal.
    for s in (s12, s8):
        assert 0.29 < s.translation_step < 0.43


def test_mirrored_frame_is_normalised(tmp_path: Path) -> None:
    scan = _tiny_scan(tmp_path)
    original = load_scene(scan).poses.copy()
    mat = sio.loadmat(str(scan / "image_structs.mat"))
    for rec in mat["image_structs"][0]:
        rec["world_pos"][2] *= -1
        rec["direction"][2] *= -1
    sio.savemat(str(scan / "image_structs.mat"), {"image_structs": mat["image_structs"], "scale": mat["scale"]})
    s = load_scene(scan)
    assert s.mirrored
    np.testing.assert_allclose(np.cos(s.poses[:, 2]), np.cos(original[:, 2]), atol=1e-9)
    np.testing.assert_allclose(s.poses[:, :2], original[:, :2], atol=1e-9)
    assert np.median(s._pointer_angle_diffs(MOVES.index("rotate_ccw"))) > 0


def test_scan_two_moves_objects(synth_root: Path) -> None:
    from aod_lerobot.avdb.synth.generate import LAYOUT_FILE

    a = json.loads((synth_root / "Home_001_1" / LAYOUT_FILE).read_text())["layout"]["blocks"]
    b = json.loads((synth_root / "Home_001_2" / LAYOUT_FILE).read_text())["layout"]["blocks"]
    walls = lambda bl: [x for x in bl if x["kind"] != "object"]  # noqa: E731
    objs = lambda bl: {x["instance_id"]: tuple(x["lo"]) for x in bl if x["kind"] == "object"}  # noqa: E731
    assert walls(a) == walls(b)
    oa, ob = objs(a), objs(b)
    assert set(oa) == set(ob)
    assert sum(oa[k] != ob[k] for k in oa) >= len(oa) // 2


def test_deterministic(tmp_path: Path) -> None:
    from aod_lerobot.avdb.synth import SynthConfig, make_homes

    SMALL = SynthConfig(size=(3.6, 3.0), rotations=12, resolution=(160, 90), n_objects=8)
    p1 = make_homes(tmp_path / "a", [4], [1], seed=11, cfg=SMALL, workers=1, progress=False)[0]
    p2 = make_homes(tmp_path / "b", [4], [1], seed=11, cfg=SMALL, workers=2, progress=False)[0]
    assert (p1 / "annotations.json").read_text() == (p2 / "annotations.json").read_text()
    assert (p1 / "high_res_depth" / "000410000010103.png").read_bytes() == (p2 / "high_res_depth" / "000410000010103.png").read_bytes()


# --- malformed input ---------------------------------------------------------------------------


@pytest.fixture()
def tiny(tmp_path: Path) -> Path:
    return _tiny_scan(tmp_path)


def _edit_annotations(scan: Path, fn) -> None:  # noqa: ANN001
    path = scan / "annotations.json"
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def _raises(scan: Path, file: str, image: str | None, field: str | None) -> AVDBFormatError:
    with pytest.raises(AVDBFormatError) as info:
        load_scene(scan)
    err = info.value
    assert err.file.endswith(file), err
    assert err.image == image, err
    assert err.field == field, err
    assert file in str(err) and (image is None or image in str(err)) and (field is None or field in str(err))
    return err


def test_missing_files(tiny: Path) -> None:
    (tiny / "image_structs.mat").rename(tiny / "x.mat")
    _raises(tiny, "image_structs.mat", None, None)
    (tiny / "x.mat").rename(tiny / "image_structs.mat")
    (tiny / "annotations.json").rename(tiny / "a.json")
    _raises(tiny, "annotations.json", None, None)
    (tiny / "a.json").rename(tiny / "annotations.json")
    (tiny / "jpg_rgb" / "000910000020101.jpg").unlink()
    _raises(tiny, "jpg_rgb", "000910000020101.jpg", "jpg_rgb")
    with pytest.raises(AVDBFormatError, match="does not exist"):
        load_scene(tiny.parent / "Home_404_1")


def test_bad_json(tiny: Path) -> None:
    (tiny / "annotations.json").write_text('{"000910000010101.jpg": {"forward": ')
    err = _raises(tiny, "annotations.json", None, None)
    assert "line 1" in str(err)


def test_pointer_to_missing_image(tiny: Path) -> None:
    _edit_annotations(tiny, lambda d: d["000910000010101.jpg"].update(left="000919999990101.jpg"))
    _raises(tiny, "annotations.json", "000910000010101.jpg", "left")


def test_box_outside_image(tiny: Path) -> None:
    _edit_annotations(tiny, lambda d: d["000910000010101.jpg"].update(bounding_boxes=[[10, 5, 81, 30, 12, 1]]))
    _raises(tiny, "annotations.json", "000910000010101.jpg", "bounding_boxes[0]")


def test_mat_without_fields(tiny: Path) -> None:
    mat = sio.loadmat(str(tiny / "image_structs.mat"))
    arr = mat["image_structs"]
    keep = [f for f in arr.dtype.names if f != "world_pos"]
    new = np.zeros(arr.shape, dtype=[(f, object) for f in keep])
    for f in keep:
        for i in range(arr.shape[1]):
            new[0, i][f] = arr[0, i][f]
    sio.savemat(str(tiny / "image_structs.mat"), {"image_structs": new, "scale": mat["scale"]})
    _raises(tiny, "image_structs.mat", None, "world_pos")
    sio.savemat(str(tiny / "image_structs.mat"), {"image_structs": arr})
    _raises(tiny, "image_structs.mat", None, "scale")


def test_lenient_mode_reports_what_it_skips(tiny: Path) -> None:
    def corrupt(d: dict) -> None:
        d["000910000010101.jpg"]["bounding_boxes"].append([0, 0, 999, 10, 12, 1])
        d["000910000030101.jpg"]["forward"] = "nope.jpg"

    _edit_annotations(tiny, corrupt)
    s = load_scene(tiny, strict=False)
    assert len(s.skipped) == 2
    assert {(e.image, e.field) for e in s.skipped} == {("000910000010101.jpg", "bounding_boxes[1]"), ("000910000030101.jpg", "forward")}
    assert len(s.boxes[0]) == 1  # the good box is kept
    assert s.summary()["skipped_records"] == 2


def test_find_scans(synth_root: Path, tmp_path: Path) -> None:
    assert [p.name for p in find_scans(synth_root)] == ["Home_001_1", "Home_001_2", "Home_002_1"]
    assert find_scans(synth_root / "Home_002_1") == [synth_root / "Home_002_1"]
    with pytest.raises(AVDBFormatError):
        find_scans(tmp_path)


def test_interrupted_writer_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), ScanWriter(tmp_path, "Home_008_1") as w:
        w.write_pixels("000810000010101.jpg", np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16))
        raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
    shutil.rmtree(tmp_path, ignore_errors=True)
