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


def test_a_split_with_n_train_homes_renders_the_first_n_and_every_test_scan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from aod_lerobot.avdb.synth.generate import load_split

    spec = load_split("many_homes")
    assert len(spec["train"]) == 64 and len(spec["ue_test"]) == 8 and len(spec["ke_test"]) == 4
    homes = lambda names: {n.rsplit("_", 1)[0] for n in names}  # noqa: E731
    assert not homes(spec["ue_test"]) & homes(spec["train"])  # UE: never trained on
    assert homes(spec["ke_test"]) <= homes(spec["train"][:4])  # KE: known to every prefix of 4 train homes or more
    small = ["--resolution", "32x18", "--rotations", "4", "--workers", "1"]
    assert main(["scenes", "make", "--split", "many_homes", "--train-homes", "2", "--out", str(tmp_path / "s"), *small]) == 0
    made = sorted(p.name for p in (tmp_path / "s").iterdir() if p.is_dir())
    assert made == sorted(spec["train"][:2] + spec["ke_test"] + spec["ue_test"])
    assert "train: Home_001_1, Home_002_1\n" in capsys.readouterr().out
    # A bigger prefix adds train homes and leaves the test scans as they were.
    before = {n: (tmp_path / "s" / n / "annotations.json").stat().st_mtime_ns for n in spec["ue_test"]}
    assert main(["scenes", "make", "--split", "many_homes", "--train-homes", "3", "--out", str(tmp_path / "s"), *small]) == 0
    assert (tmp_path / "s" / "Home_003_1").is_dir()
    assert before == {n: (tmp_path / "s" / n / "annotations.json").stat().st_mtime_ns for n in spec["ue_test"]}
    assert main(["scenes", "make", "--split", "many_homes", "--train-homes", "65", "--out", str(tmp_path / "s"), *small]) == 2
    assert "--train-homes must be in [1, 64]" in capsys.readouterr().err
    assert main(["scenes", "make", "--train-homes", "3", "--out", str(tmp_path / "t")]) == 2
