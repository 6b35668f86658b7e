from __future__ import annotations

from pathlib import Path

import pytest

from aod_lerobot.avdb import load_scene
from aod_lerobot.cli import main


def test_scenes_make_info_show(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "avdb"
    args = ["--homes", "1", "--scans", "2", "--seed", "1", "--resolution", "64x36", "--rotations", "8", "--workers", "1"]
    assert main(["scenes", "make", "--out", str(out), *args]) == 0
    assert "wrote 2 scans" in capsys.readouterr().out
    s = load_scene(out / "Home_001_2")
    assert s.n_rotations == 8 and s.image_size == (64, 36)
    assert main(["scenes", "info", str(out)]) == 0
    text = capsys.readouterr().out
    for col in ("images", "positions", "rotations", "instances", "boxes", "stn_edges", "empty_pointers"):
        assert col in text
    assert "Home_001_1" in text and "Home_001_2" in text
    png = tmp_path / "map.png"
    assert main(["scenes", "show", str(out / "Home_001_1"), "--out", str(png)]) == 0 and png.stat().st_size > 10_000
    view = tmp_path / "view.png"
    name = next(s.image_names[i] for i in range(len(s)) if s.boxes[i])
    assert main(["scenes", "show", str(out / "Home_001_2"), "--image", name, "--out", str(view)]) == 0 and view.is_file()


def test_scenes_info_reports_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "Home_001_1").mkdir()
    (tmp_path / "Home_001_1" / "annotations.json").write_text("{not json")
    assert main(["scenes", "info", str(tmp_path / "Home_001_1")]) == 2
    assert "annotations.json" in capsys.readouterr().err
