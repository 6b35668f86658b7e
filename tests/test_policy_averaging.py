"""Weight averaging of one training's checkpoints (`policies/averaging.py`, `aod policy average`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from aod_lerobot.cli import main as aod
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy
from aod_lerobot.policies.averaging import SOURCES, WEIGHTS, average_checkpoints, run_checkpoints


def _shifted_copy(src: Path, dest: Path, scale: float) -> Path:
    """A copy of a saved policy with every float tensor moved by `scale` times a fixed random tensor (as a
    later checkpoint of the same training would differ)."""
    shutil.copytree(src, dest)
    state = load_file(str(src / WEIGHTS))
    gen = torch.Generator().manual_seed(0)
    moved = {k: v + scale * torch.randn(v.shape, generator=gen, dtype=v.dtype) if v.is_floating_point() else v for k, v in state.items()}
    save_file(moved, str(dest / WEIGHTS), metadata={"format": "pt"})
    return dest


def test_the_average_is_the_mean_of_every_float_tensor_and_loads_as_a_policy(bc_checkpoint: Path, tmp_path: Path) -> None:
    a = _shifted_copy(bc_checkpoint, tmp_path / "a", 0.0)
    b = _shifted_copy(bc_checkpoint, tmp_path / "b", 0.1)
    c = _shifted_copy(bc_checkpoint, tmp_path / "c", -0.04)
    out = average_checkpoints([a, b, c], tmp_path / "avg")
    sa, sb, sc, avg = (load_file(str(p / WEIGHTS)) for p in (a, b, c, out))
    assert set(avg) == set(sa)
    for k, v in avg.items():
        if v.is_floating_point():
            assert torch.allclose(v, (sa[k] + sb[k] + sc[k]) / 3, atol=1e-6), k
        else:
            assert torch.equal(v, sa[k]), k
    assert any(not torch.equal(avg[k], sa[k]) for k in avg if avg[k].is_floating_point())
    policy = AODBCPolicy.from_pretrained(out)  # strict: every tensor of the architecture is in the file
    loaded = policy.state_dict()
    assert all(torch.equal(loaded[k], avg[k]) for k in avg)
    sources = json.loads((out / SOURCES).read_text())
    assert sources["checkpoints"] == [str(a), str(b), str(c)]
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob("*.old"))


def test_averaging_copies_of_one_checkpoint_changes_nothing(bc_checkpoint: Path, tmp_path: Path) -> None:
    out = average_checkpoints([bc_checkpoint, bc_checkpoint], tmp_path / "avg")
    same, orig = load_file(str(out / WEIGHTS)), load_file(str(bc_checkpoint / WEIGHTS))
    assert all(torch.equal(same[k], orig[k]) for k in orig)


def test_checkpoints_of_other_trainings_are_refused_naming_file_and_field(bc_checkpoint: Path, tmp_path: Path) -> None:
    other = _shifted_copy(bc_checkpoint, tmp_path / "other", 0.0)
    cfg = json.loads((other / "config.json").read_text())
    cfg["dropout"] = 0.3
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(AODInputError, match=r"other/config\.json: field 'dropout'"):
        average_checkpoints([other, bc_checkpoint], tmp_path / "avg")
    stats = _shifted_copy(bc_checkpoint, tmp_path / "stats", 0.0)
    proc = next(stats.glob("policy_preprocessor_*.safetensors"))
    tensors = load_file(str(proc))
    save_file({k: v + 1 if v.is_floating_point() else v for k, v in tensors.items()}, str(proc))
    with pytest.raises(AODInputError, match=rf"{proc.name}: differs .*normalisation statistics"):
        average_checkpoints([stats, bc_checkpoint], tmp_path / "avg")
    bn = _shifted_copy(bc_checkpoint, tmp_path / "bn", 0.0)
    state = load_file(str(bn / WEIGHTS))
    save_file({**state, "backbone.bn.running_mean": torch.zeros(4)}, str(bn / WEIGHTS))
    with pytest.raises(AODInputError, match="BatchNorm statistic"):
        average_checkpoints([bn, bn], tmp_path / "avg")
    with pytest.raises(AODInputError, match="at least two"):
        average_checkpoints([bc_checkpoint], tmp_path / "avg")
    assert not (tmp_path / "avg").exists()


def test_aod_policy_average_takes_a_run_folder_from_a_step(bc_checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    for step, scale in ((10, 0.0), (20, 0.1), (30, 0.2)):
        _shifted_copy(bc_checkpoint, run / "checkpoints" / f"{step:06d}" / "pretrained_model", scale)
    (run / "checkpoints" / "last").symlink_to(run / "checkpoints" / "000030")  # as lerobot-train leaves it
    assert [p.parent.name for p in run_checkpoints(run, 20)] == ["000020", "000030"]
    with pytest.raises(AODInputError, match="no checkpoint at step 40 or later"):
        run_checkpoints(run, 40)
    out = tmp_path / "avg"
    assert aod(["policy", "average", "--run", str(run), "--from-step", "20", "--out", str(out)]) == 0
    assert "averaged 2 checkpoints" in capsys.readouterr().out
    assert [Path(p).parent.name for p in json.loads((out / SOURCES).read_text())["checkpoints"]] == ["000020", "000030"]
    assert aod(["policy", "average", "--run", str(run), "--out", str(out)]) == 2  # exists, no --overwrite
    assert "exists" in capsys.readouterr().err
    assert aod(["policy", "average", "--run", str(run), "--out", str(out), "--overwrite"]) == 0
    assert len(json.loads((out / SOURCES).read_text())["checkpoints"]) == 3
