from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from aod_lerobot.avdb import load_scene
from aod_lerobot.avdb.scene import difficulty_of
from aod_lerobot.avdb.synth.generate import LAYOUT_FILE
from aod_lerobot.avdb.synth.layout import CAMERA_HEIGHT, Block, HomeLayout, Room
from aod_lerobot.avdb.synth.render import MIN_DEPTH_M, Camera, Renderer, boxes_from_instances, depth_to_mm


def _renderer_of(scan: Path) -> Renderer:
    meta = json.loads((scan / LAYOUT_FILE).read_text())
    return Renderer(HomeLayout.from_json(meta["layout"]), Camera(*meta["config"]["resolution"]))


def test_boxes_match_rendered_masks(synth_root: Path) -> None:
    scan = synth_root / "Home_001_1"
    s = load_scene(scan)
    r = _renderer_of(scan)
    with_boxes = [i for i in range(len(s)) if s.boxes[i]][:25]
    assert with_boxes
    for i in with_boxes:
        x, y, beta = s.poses[i]
        out = r.render(x, y, beta)
        masks = boxes_from_instances(out.instance, min_pixels=4)
        assert {b.instance_id for b in s.boxes[i]} == set(masks)
        for b in s.boxes[i]:
            x1, y1, x2, y2, _ = masks[b.instance_id]
            assert (b.x1, b.y1, b.x2, b.y2) == (x1, y1, x2, y2)
            # Tight: the mask touches every side of its box.
            m = out.instance[int(b.y1) : int(b.y2), int(b.x1) : int(b.x2)] == b.instance_id
            assert m[0].any() and m[-1].any() and m[:, 0].any() and m[:, -1].any()
            assert b.difficulty == difficulty_of(b.width, b.height, r.camera.width / 1920)


def test_depth_agrees_with_geometry() -> None:
    # A closed 4 m x 3 m room and one box: distances are known in closed form.
    W, D = 4.0, 3.0
    walls = [
        Block((-0.1, -0.1, 0), (W + 0.1, 0, 2.5), "wall"), Block((-0.1, D, 0), (W + 0.1, D + 0.1, 2.5), "wall"),
        Block((-0.1, 0, 0), (0, D, 2.5), "wall"), Block((W, 0, 0), (W + 0.1, D, 2.5), "wall"),
    ]  # fmt: skip
    cube = Block((2.5, 1.3, 0.8), (2.9, 1.7, 1.2), "object", instance_id=12)
    layout = HomeLayout((W, D), [Room((0, 0), (W, D), (0.8, 0.8, 0.8))], walls + [cube])
    cam = Camera(160, 90)
    r = Renderer(layout, cam)
    out = r.render(1.0, 1.5, 0.0)  # looking along +x at the cube's face x = 2.5
    u = int(cam.cx)
    v = int(cam.cy)
    assert out.instance[v, u] == 12
    assert math.isclose(out.depth_m[v, u], 1.5, abs_tol=1e-6)
    # z-depth, not ray length: the same plane has the same depth off-centre.
    cols = np.nonzero(out.instance[v] == 12)[0]
    np.testing.assert_allclose(out.depth_m[v, cols], 1.5, atol=1e-6)
    # Above the cube the far wall (x = 4) is seen at depth 3.
    assert math.isclose(out.depth_m[2, u], 3.0, abs_tol=1e-6)
    # The floor at row v is at distance h / slope.
    row = cam.height - 1
    slope = (row + 0.5 - cam.cy) / cam.fy
    assert math.isclose(out.depth_m[row, u], CAMERA_HEIGHT / slope, rel_tol=1e-5)
    # Turning 90 degrees left faces the wall y = 3 at 1.5 m.
    assert math.isclose(r.render(1.0, 1.5, math.pi / 2).depth_m[v, u], 1.5, abs_tol=1e-6)
    mm = depth_to_mm(np.array([[1.5, MIN_DEPTH_M / 2, np.inf]]))
    assert mm.tolist() == [[1500, 0, 0]]


def test_stored_depth_is_the_rendered_depth(synth_root: Path) -> None:
    scan = synth_root / "Home_002_1"
    s = load_scene(scan)
    r = _renderer_of(scan)
    for i in (0, len(s) // 2, len(s) - 1):
        x, y, beta = s.poses[i]
        np.testing.assert_array_equal(s.depth(s.image_names[i]), depth_to_mm(r.render(x, y, beta).depth_m))


def test_instances_are_distinct_in_appearance() -> None:
    from aod_lerobot.avdb.synth.layout import instance_colours

    keys = {(tuple(np.round(instance_colours(i)[0], 2)), instance_colours(i)[2]) for i in range(1, 34)}
    assert len(keys) == 33
