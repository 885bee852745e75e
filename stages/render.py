"""``pake render`` / ``pake play``: watch a policy — a GIF/MP4 headless, or a live PyBullet window."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pybullet as p

from pake.artifacts import ArtifactStore
from pake.artifacts.atomic import atomic_path
from pake.config import from_dict
from pake.errors import PakeError
from pake.llc.env import LLCEnv, LLCEnvConfig
from pake.mdp.commands import N_TORSO, Commands, CommandSampler, arm_outside_limits
from pake.mdp.frames import rot_z
from pake.output_paths import check_writable_file
from pake.rl.frozen import FrozenPolicy
from pake.robot import load_spec
from pake.sim.render import overlay


def check_video_path(out: Path) -> None:
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise PakeError(f"--out {out}: expected a .gif or .mp4 file")
    check_writable_file(out, "--out")


def write_video(frames: list[np.ndarray], out: Path, fps: int) -> Path:
    """GIF or MP4 by suffix, written aside and renamed (no half-written video on a crash)."""
    import imageio.v2 as imageio

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=out.suffix) as tmp:  # imageio picks the format by the suffix
        if out.suffix.lower() == ".gif":
            imageio.mimsave(tmp, frames, duration=1000.0 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps)
    return out


def _setup(llc_ref: str, store: ArtifactStore, robot: str, gui: bool, command: dict | None, seed: int):
    spec = load_spec(robot)
    art = store.load(llc_ref, "llc", robot_hash=spec.hash)
    cfg = from_dict(LLCEnvConfig, art.config["env"], source=f"llc {art.path} config:")
    cfg = replace(cfg, world=replace(cfg.world, gui=gui), commands=replace(cfg.commands, standing_prob=0.0))
    env = LLCEnv(spec, cfg)
    env.set_curriculum(1.0)
    sampler = CommandSampler(spec, cfg.commands)
    command = command or {}
    if "vel" in command:
        cmd = Commands(vel=np.array(command["vel"]), base=np.array(command["base"]), arm=spec.nominal_arm.copy())
    else:
        cmd = sampler.sample(np.random.default_rng(seed), u=1.0)
    if "arm" in command:
        cmd.arm = _arm_targets(spec, command["arm"])
    sampler.set_ee_target(cmd)
    return env, FrozenPolicy.load(art.path), cmd


def _arm_targets(spec, arm: list[float]) -> np.ndarray:
    """``--arm``'s joint targets, refused (one line) unless one per arm joint within its range."""
    low, high = spec.ref_low[N_TORSO:], spec.ref_high[N_TORSO:]
    q = np.asarray(arm, dtype=float)
    if q.shape != low.shape or arm_outside_limits(spec, q):
        bounds = ", ".join(f"[{a:.2f}, {b:.2f}]" for a, b in zip(low, high))
        raise PakeError(
            f"--arm {','.join(f'{v:g}' for v in arm)}: expected {len(low)} joint angles [rad] within {bounds}"
        )
    return q


def render_llc(
    llc_ref: str, store: ArtifactStore, robot: str, out: Path, seconds: float, fps: int, seed: int, command: dict | None
) -> Path:
    check_video_path(out)
    env, policy, cmd = _setup(llc_ref, store, robot, False, command, seed)
    obs, _ = env.reset(seed=seed, options={"commands": cmd})
    every = max(1, round(1.0 / (fps * env.cfg.world.control_dt)))
    frames = []
    for t in range(int(seconds / env.cfg.world.control_dt)):
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if t % every == 0:
            frames.append(env.render())
        if terminated or truncated:
            break
    env.close()
    return write_video(frames, out, fps)


def play_llc(llc_ref: str, store: ArtifactStore, robot: str, seed: int, command: dict | None) -> None:
    """Run the policy in real time in a PyBullet window, resampling commands each episode."""
    try:
        env, policy, cmd = _setup(llc_ref, store, robot, True, command, seed)
    except Exception as exc:  # pybullet raises a bare error without a display
        if isinstance(exc, PakeError):
            raise
        raise PakeError(f"--gui: cannot open a PyBullet window ({exc}); use `pake render` headless") from exc
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed, options={"commands": cmd})
    dt = env.cfg.world.control_dt
    while True:
        t0 = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if terminated or truncated:
            obs, _ = env.reset(options={"commands": cmd if command else env.sampler.sample(rng, 1.0)})
        time.sleep(max(0.0, dt - (time.perf_counter() - t0)))


def _target_marker(world) -> int:
    """A visual-only sphere (no collision, no mass) that shows the EE target in renders."""
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.03, rgbaColor=[1, 0.2, 0.1, 0.9], physicsClientId=world.cid)
    return p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=world.cid)


def render_hlc(hlc_ref: str, store: ArtifactStore, robot: str, out: Path, seconds: float, fps: int, seed: int) -> Path:
    """The whole system (PAKE) tracking a random Bézier EE trajectory while walking, target drawn."""
    from pake.eval.methods import METHODS, MethodInputs
    from pake.hlc.env import HLCEnvConfig

    check_video_path(out)
    spec = load_spec(robot)
    hlc = store.load(hlc_ref, "hlc", robot_hash=spec.hash)
    knf = store.load_input(hlc, "knf", "knf", robot_hash=spec.kinematic_hash)
    cfg = from_dict(HLCEnvConfig, hlc.config["env"], source=f"hlc {hlc.path} config:")
    cfg.llc.episode_s = seconds
    env = METHODS["PAKE"].build(MethodInputs(spec, cfg, hlc.path, knf_ref=str(knf.path), artifacts_dir=str(store.root)))
    env.reset(seed=seed)
    world = env.llc.world
    marker = _target_marker(world)
    every = max(1, round(1.0 / (fps * cfg.llc.world.control_dt)))  # env.step is one LLC step
    frames, k = [], 0
    while True:
        _, _, terminated, truncated, _ = env.step(None)
        if k % every == 0:
            c = env.llc.ctx
            target_w = rot_z(c.yaw) @ c.cmd.ee_pos + np.array([c.state.base_pos[0], c.state.base_pos[1], 0.0])
            p.resetBasePositionAndOrientation(marker, target_w.tolist(), [0, 0, 0, 1], physicsClientId=world.cid)
            err = float(np.linalg.norm(c.ee_pos_h - c.cmd.ee_pos))
            frame = env.llc.render()
            t = env.llc.t * cfg.llc.world.control_dt
            frames.append(overlay(frame, [f"PAKE   EE target (red) error {err:.3f} m   t {t:.1f} s"], bottom=True))
        k += 1
        if terminated or truncated:
            break
    env.close()
    return write_video(frames, out, fps)
