"""Shipping a sweep's compact results: every member's checkpoint under its point's name, the
tables, and a manifest whose checksums catch a changed or missing file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_sweeps import _record

from taichi_capillary.config import to_dict
from taichi_capillary.runs import RunFolder
from taichi_capillary.sweeps import sweep_config
from taichi_capillary.sweeps.shard import shard_folder
from taichi_capillary.sweeps.shipping import ship, verify


def _fake_sweep(out: Path, complete: bool = True):
    sweep = sweep_config("tiny", members_per_point=2, members_per_shard=2)
    (out / "sweep.json").parent.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps({"config": json.loads(json.dumps(
        to_dict(sweep)))}))
    for name in ("summary.csv", "phase_diagram.h5"):
        (out / name).write_bytes(b"table " + name.encode())
    for index, rows in enumerate(sweep.shards()):
        run = RunFolder(shard_folder(out, index))
        (run.path / "train" / "checkpoints").mkdir(parents=True)
        records = []
        for member, row in enumerate(rows):
            (run.path / "train" / "checkpoints" / f"member_{member:03d}.pt").write_bytes(
                f"weights of {row['seed']}".encode())
            records.append(_record(row["point"], row["radius_um"], row["speed_bl_per_s"],
                                   row["replicate"], True, seed=row["seed"]))
        run.write_json(RunFolder.RESULT, {"shard": index, "members": records})
        if complete or index == 0:
            run.mark_complete("done")
    return sweep


def test_shipped_checkpoints_are_named_by_their_point_and_match_the_records(tmp_path) -> None:
    sweep = _fake_sweep(tmp_path / "sweep")
    manifest = ship(tmp_path / "sweep", tmp_path / "shipped")
    assert manifest["members"] == len(sweep.members())
    members = json.loads((tmp_path / "shipped" / "members.json").read_text())["members"]
    for member in members:
        shipped = (tmp_path / "shipped" / member["checkpoint"]).read_bytes()
        assert shipped == f"weights of {member['seed']}".encode()  # the member's own file
        assert f"a{member['radius_um']:g}_v{member['speed_bl_per_s']:g}" in member["checkpoint"]
    assert verify(tmp_path / "shipped") == []
    (tmp_path / "shipped" / "summary.csv").write_text("edited")
    (tmp_path / "shipped" / members[0]["checkpoint"]).unlink()
    assert sorted(verify(tmp_path / "shipped")) == sorted(
        ["summary.csv: changed", f"{members[0]['checkpoint']}: missing"])


def test_an_incomplete_sweep_is_not_shipped(tmp_path) -> None:
    _fake_sweep(tmp_path / "sweep", complete=False)
    with pytest.raises(RuntimeError, match="not complete"):
        ship(tmp_path / "sweep", tmp_path / "shipped")
