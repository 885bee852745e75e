"""HLC/evaluation building blocks: rational Bézier trajectories, slerp, metrics, workspace."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pake.eval import metrics as M
from pake.hlc.bezier import RationalBezier, sample_trajectory, slerp
from pake.kinematics import PartialChain
from pake.robot import load_spec

SPEC = load_spec()


def curve(weights=(1.0, 1.0, 1.0, 1.0)) -> RationalBezier:
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1, 0], [0.0, 1, 0]])
    q0 = np.array([1.0, 0, 0, 0])
    q1 = np.array([math.cos(0.5), 0, 0, math.sin(0.5)])  # 1 rad about z
    return RationalBezier(pts, np.array(weights), q0, q1, duration=2.0)


def test_bezier_starts_and_ends_at_the_end_control_points():
    c = curve((1, 500, 7, 3))
    assert c.position(0.0) == pytest.approx(c.points[0])
    assert c.position(2.0) == pytest.approx(c.points[3])
    assert c.position(5.0) == pytest.approx(c.points[3])  # clamped after the duration


def test_a_heavy_weight_pulls_the_curve_to_its_control_point():
    light, heavy = curve(), curve((1, 2000, 1, 1))
    mid = 0.5
    d_light = np.linalg.norm(light.position(mid) - light.points[1])
    d_heavy = np.linalg.norm(heavy.position(mid) - heavy.points[1])
    assert d_heavy < 0.1 * d_light


def test_equal_weights_give_the_polynomial_bezier():
    c = curve()
    s = 0.3
    b = np.array([(1 - s) ** 3, 3 * s * (1 - s) ** 2, 3 * s**2 * (1 - s), s**3])
    assert c.position(s * c.duration) == pytest.approx(b @ c.points)


def test_slerp_is_unit_and_constant_speed():
    c = curve()
    t = np.linspace(0, 2, 21)
    q = c.orientation(t)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert q[0] == pytest.approx(c.quat_start) and q[-1] == pytest.approx(c.quat_end)
    angles = 2 * np.arccos(np.clip(q[:, 0], -1, 1))  # rotation about z from identity
    assert np.allclose(np.diff(angles), 0.05, atol=1e-9)


def test_slerp_takes_the_short_way():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = -np.array([math.cos(0.2), 0, 0, math.sin(0.2)])  # the same rotation as +q1
    mid = slerp(q0, q1, 0.5)
    assert 2 * math.acos(mid[0]) == pytest.approx(0.2)


def test_sampled_control_points_are_reachable_ee_poses():
    chain = PartialChain.from_spec(SPEC)
    rng = np.random.default_rng(0)
    traj = sample_trajectory(chain, SPEC, rng, duration=5.0)
    assert traj.points.shape == (4, 3)
    assert np.all((traj.weights >= 1) & (traj.weights <= 2000))
    assert np.linalg.norm(traj.quat_start) == pytest.approx(1.0)
    again = sample_trajectory(chain, SPEC, np.random.default_rng(0), duration=5.0)
    assert np.array_equal(traj.points, again.points)  # one seed, one trajectory


def test_metrics_on_synthetic_errors():
    p = np.array([[0.0, 0, 0], [0.3, 0.4, 0]])
    assert M.position_error(p, np.zeros(3)).tolist() == pytest.approx([0.0, 0.5])
    a = 0.3
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    assert M.orientation_error(rz, np.eye(3)) == pytest.approx(a)
    assert M.planar_velocity_error(np.array([1.0, 1.0, 5.0]), np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    assert M.yaw_rate_error(0.2, -0.3) == pytest.approx(0.5)
    per_step = np.r_[np.full(200, 9.0), np.full(100, 1.0)]  # large while settling, then 1
    assert M.episode_mean(per_step, settle_steps=200) == pytest.approx(1.0)
    assert math.isnan(M.episode_mean(per_step[:100], settle_steps=200))
    s = M.summarize([1.0, 2.0, 3.0, float("nan")])
    assert s["mean"] == pytest.approx(2.0) and s["n"] == 3 and s["median"] == pytest.approx(2.0)


def test_feasible_workspace_volume_and_torso_exclusion():
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    inside = np.array([[0.5, 0.5, 0.5]])
    targets = np.vstack((cube, inside, [[5.0, 5.0, 5.0]]))
    pos = np.r_[np.zeros(9), 1.0]  # the far point fails every position threshold
    ori = np.zeros(10)
    # The torso box (0.2 m a side, inside the unit cube) is a region subtracted from the hull.
    vol = M.feasible_workspace(targets, pos, ori, torso_center=np.array([0.5, 0.5, 0.5]), torso_size=np.full(3, 0.2))
    assert vol["pos<0.10"] == pytest.approx(1.0 - 0.2**3)
    ori_bad = np.r_[np.ones(8), 0.0, 0.0]
    vol = M.feasible_workspace(targets, pos, ori_bad, np.array([0.5, 0.5, 0.5]), np.full(3, 0.2))
    assert vol["ori<0.20"] == 0.0 and vol["pos<0.10"] == pytest.approx(1.0 - 0.2**3)


def test_bench_hlc_prints_the_design_contract(tmp_path):
    """`pake bench hlc` measures both ways of stepping the system env, and the batch with its
    decodes in torch, and reports their ratios."""
    from pake.bench.hlc import bench_hlc

    res = bench_hlc(None, None, str(tmp_path), n_envs=2, seconds=0.1)
    assert res["bench"] == "hlc" and set(res) >= {"metrics", "ratios", "machine"}
    m = res["metrics"]
    assert m["single_hlc_steps_per_s"] > 0 and m["batched_hlc_steps_per_s"] > 0
    assert res["ratios"]["batched_vs_single"] == pytest.approx(
        m["batched_hlc_steps_per_s"] / m["single_hlc_steps_per_s"], rel=0.05
    )
    assert res["ratios"]["onnx_vs_torch_decode"] == pytest.approx(
        m["batched_hlc_steps_per_s"] / m["batched_torch_decode_hlc_steps_per_s"], rel=0.05
    )


def test_learning_curve_draws_each_training_phase_as_its_own_line(tmp_path):
    """The HLC stage's phases each count steps from 0; the plot must not join them."""
    from pake.rl.curves import plot_curve, run_segments

    assert run_segments([0.1, 0.2, 0.3, 0.1, 0.2]) == [(0, 3), (3, 5)]
    assert run_segments([0.1, 0.2]) == [(0, 2)]
    csv_path = tmp_path / "learning_curve_hlc.csv"
    csv_path.write_text("steps,reward,fall_rate\n8192,1,0.9\n16384,2,0.8\n8192,3,0.7\n16384,4,0.6\n")
    assert plot_curve(csv_path, tmp_path / "c.png").stat().st_size > 0


def test_training_order_is_configurable_and_checked():
    from pake.config import resolve
    from pake.errors import PakeError
    from stages.train_hlc import PROFILES, HLCTrainConfig

    assert resolve(HLCTrainConfig, PROFILES, "local", []).order == ("llc", "hlc")  # LLC first
    assert resolve(HLCTrainConfig, PROFILES, "local", ['order=["hlc","llc"]']).order == ("hlc", "llc")
    with pytest.raises(PakeError, match="order"):
        resolve(HLCTrainConfig, PROFILES, "local", ['order=["llc","llc"]'])
