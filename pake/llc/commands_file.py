"""Per-episode commands from a CSV or JSON file, for ``pake eval-llc --commands FILE``."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from pake.errors import PakeError
from pake.mdp.commands import CommandRanges, Commands, CommandSampler, arm_outside_limits

REQUIRED = ("vx", "vy", "wz", "h", "roll", "pitch")


def _full_range(ranges: CommandRanges, name: str) -> tuple[float, float]:
    key = {"vx": "vx", "vy": "vy", "wz": "wz", "h": "height", "roll": "roll", "pitch": "pitch"}[name]
    return getattr(ranges, key)[1]


def load_commands(path: Path, sampler: CommandSampler) -> list[Commands]:
    """Rows of vx, vy, wz, h, roll, pitch (+ optional joint1…joint6); values must lie in the full
    command ranges and the arm's limits. Arm joints default to the home posture, so a column of
    any other name (a misspelt ``joint_1``) is refused rather than ignored."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise PakeError(f"--commands {path}: cannot read ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise PakeError(f"--commands {path}: not a text file (expected CSV or JSON rows)") from None
    try:
        rows = json.loads(text) if path.suffix.lower() == ".json" else list(csv.DictReader(text.splitlines()))
    except json.JSONDecodeError as exc:
        raise PakeError(f"--commands {path}: not valid JSON ({exc})") from exc
    except csv.Error as exc:
        raise PakeError(f"--commands {path}: not valid CSV ({exc})") from exc
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        raise PakeError(f"--commands {path}: expected a non-empty list of rows with columns {list(REQUIRED)}")
    spec = sampler.spec
    arm_names = spec.ref_arm_joints
    known = [*REQUIRED, *arm_names]
    out = []
    for i, row in enumerate(rows, start=1):
        if None in row:  # csv.DictReader: more values than the header has columns
            raise PakeError(f"--commands {path}: row {i} has more values than the header has columns")
        unknown = [c for c in row if c not in known]
        if unknown:
            raise PakeError(f"--commands {path}: row {i} has unknown column(s) {unknown}; expected {known}")
        missing = [c for c in REQUIRED if c not in row or row[c] in ("", None)]
        if missing:
            raise PakeError(f"--commands {path}: row {i} lacks column(s) {missing}")
        try:
            v = {c: float(row[c]) for c in REQUIRED}
            arm = np.array(
                [float(spec.nominal_arm[k] if row.get(n) in (None, "") else row[n]) for k, n in enumerate(arm_names)]
            )
        except (TypeError, ValueError) as exc:
            raise PakeError(f"--commands {path}: row {i} has a non-numeric value ({exc})") from None
        for c in REQUIRED:
            lo, hi = _full_range(sampler.ranges, c)
            if not lo - 1e-9 <= v[c] <= hi + 1e-9:
                raise PakeError(f"--commands {path}: row {i} {c}={v[c]} is outside [{lo}, {hi}]")
        if bad := arm_outside_limits(spec, arm):
            raise PakeError(f"--commands {path}: row {i} arm joint(s) {bad} outside their URDF limits")
        vel = np.array([v["vx"], v["vy"], v["wz"]])
        cmd = Commands(
            vel=vel,
            base=np.array([v["h"], v["roll"], v["pitch"]]),
            arm=arm,
            standing=bool(np.linalg.norm(vel) < sampler.ranges.standing_speed),
        )
        sampler.set_ee_target(cmd)
        out.append(cmd)
    return out
