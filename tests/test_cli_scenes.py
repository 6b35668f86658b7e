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


def test_input_errors_are_one_line_and_bugs_keep_their_traceback(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import aod_lerobot.cli as cli
    from aod_lerobot.avdb import AVDBFormatError

    (tmp_path / "Home_001_1").mkdir()
    (tmp_path / "Home_001_1" / "annotations.json").write_text("{not json")
    with pytest.raises(AVDBFormatError, match="annotations.json"):
        main(["--debug", "scenes", "info", str(tmp_path / "Home_001_1")])

    def bug(args: object) -> int:
        return {}["internal"]  # an internal KeyError is a bug, not an input error

    monkeypatch.setattr(cli, "_cmd_scenes_info", bug)
    with pytest.raises(KeyError, match="internal"):
        main(["scenes", "info", str(tmp_path)])


def test_untextured_scans(tmp_path: Path) -> None:
    import numpy as np

    args = ["--homes", "1", "--scans", "1", "--seed", "1", "--resolution", "64x36", "--rotations", "8", "--workers", "1"]
    assert main(["scenes", "make", "--out", str(tmp_path / "t"), *args]) == 0
    assert main(["scenes", "make", "--out", str(tmp_path / "u"), *args, "--untextured"]) == 0
    t, u = load_scene(tmp_path / "t" / "Home_001_1"), load_scene(tmp_path / "u" / "Home_001_1")
    assert t.image_names == u.image_names and np.array_equal(t.pointers, u.pointers)
    # Plain walls and floor: fewer distinct colours in the same view.
    name = t.image_names[0]
    colours = [len(np.unique(s.rgb(name).reshape(-1, 3) // 16, axis=0)) for s in (t, u)]
    assert colours[1] < colours[0]
