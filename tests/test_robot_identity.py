"""Kinematic identity apart from dynamics: the dataset and the KNF depend on the robot's
kinematics only, so a mass or rating change keeps their ids; everything that simulates changes."""

from __future__ import annotations

import shutil
from pathlib import Path

from pake.robot import load_spec
from stages import gen_dataset, train_knf, train_llc
from stages.common import StageOptions, StageRun, resolve_config

DESC = Path(__file__).resolve().parents[1] / "robot_description"


def ids(spec_path: Path, tmp_path: Path) -> dict[str, str]:
    """The smoke ids of a dataset, a KNF trained on it, and an LLC, for the robot at ``spec_path``."""
    opts = StageOptions(profile="smoke", artifacts_dir=tmp_path / "store", overrides=[f"robot={spec_path}"])
    dataset = StageRun("dataset", resolve_config(gen_dataset.DatasetConfig, gen_dataset.PROFILES, opts), opts)
    knf_cfg = resolve_config(train_knf.KnfConfig, train_knf.PROFILES, opts)
    knf = StageRun("knf", knf_cfg, opts, input_ids={"dataset": dataset.id})
    llc = StageRun("llc", resolve_config(train_llc.LLCTrainConfig, train_llc.PROFILES, opts), opts)
    return {"dataset": dataset.id, "knf": knf.id, "llc": llc.id}


def edited_robot(tmp_path: Path, old: str, new: str) -> Path:
    """A copy of the robot description at one fixed path with one URDF string replaced."""
    root = tmp_path / "robot"
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(DESC, root)
    urdf = root / "aliengo_z1.urdf"
    text = urdf.read_text()
    assert text.count(old) >= 1, old
    urdf.write_text(text.replace(old, new))
    return root / "aliengo_z1.toml"


def test_a_mass_change_keeps_dataset_and_knf_ids_and_changes_the_llc(tmp_path):
    base = ids(edited_robot(tmp_path, "<robot", "<robot"), tmp_path)
    heavier = ids(edited_robot(tmp_path, '<mass value="11.644"/>', '<mass value="12.0"/>'), tmp_path)
    assert heavier["dataset"] == base["dataset"] and heavier["knf"] == base["knf"]
    assert heavier["llc"] != base["llc"]


def test_a_rating_change_keeps_the_kinematic_hash_and_changes_the_full_one(tmp_path):
    base = load_spec(edited_robot(tmp_path, "<robot", "<robot"))
    weaker = load_spec(edited_robot(tmp_path, 'effort="35.278"', 'effort="30"'))
    assert weaker.kinematic_hash == base.kinematic_hash and weaker.hash != base.hash
    assert weaker.legs_effort[0] == 30.0


def test_a_link_offset_change_changes_every_id(tmp_path):
    base = ids(edited_robot(tmp_path, "<robot", "<robot"), tmp_path)
    # The arm mount (trunk_arm_joint origin) moves by 1 cm.
    moved = ids(edited_robot(tmp_path, 'xyz="0.2535 0 0.056"', 'xyz="0.2635 0 0.056"'), tmp_path)
    assert all(moved[k] != base[k] for k in base), (base, moved)


def test_a_leg_offset_change_changes_the_dataset_through_the_arm_body_geometry(tmp_path):
    """The hips are part of the arm–body check that filters the dataset, so moving them changes
    the dataset (and KNF) ids although the EE chain is the same."""
    base = ids(edited_robot(tmp_path, "<robot", "<robot"), tmp_path)
    moved = ids(edited_robot(tmp_path, 'xyz="0.2407 0.051 0"', 'xyz="0.25 0.051 0"'), tmp_path)
    assert moved["dataset"] != base["dataset"] and moved["llc"] != base["llc"]
