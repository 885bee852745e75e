"""Headless rendering (PyBullet's TinyRenderer) with the commands drawn over each frame."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
from PIL import Image, ImageDraw

from pake.sim.world import SimWorld

WIDTH, HEIGHT = 480, 360


def camera_image(world: SimWorld, distance: float = 1.6, elevation: float = -20.0) -> np.ndarray:
    """An RGB frame from a camera orbiting the robot at its heading + 45°."""
    pos, orn = p.getBasePositionAndOrientation(world.body, physicsClientId=world.cid)
    yaw = math.degrees(p.getEulerFromQuaternion(orn)[2])
    view = p.computeViewMatrixFromYawPitchRoll(
        [pos[0], pos[1], 0.3], distance, yaw + 45.0, elevation, 0.0, 2, physicsClientId=world.cid
    )
    proj = p.computeProjectionMatrixFOV(60.0, WIDTH / HEIGHT, 0.05, 20.0, physicsClientId=world.cid)
    _, _, rgba, _, _ = p.getCameraImage(
        WIDTH, HEIGHT, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=world.cid
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(HEIGHT, WIDTH, 4)[:, :, :3]


def overlay(frame: np.ndarray, lines: list[str], bottom: bool = False) -> np.ndarray:
    """Text lines on a white band at the top (or bottom) of the frame."""
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    band = 14 * len(lines) + 6
    y0 = HEIGHT - band if bottom else 0
    draw.rectangle([0, y0, WIDTH, y0 + band], fill=(255, 255, 255))
    for i, line in enumerate(lines):
        draw.text((6, y0 + 3 + 14 * i), line, fill=(0, 0, 0))
    return np.asarray(img)


def render_frame(world: SimWorld, ctx) -> np.ndarray:
    """A frame with the LLC's commands and the tracked quantities (heading frame)."""
    lines = []
    if ctx is not None:
        c = ctx.cmd
        lines = [
            f"cmd  vx {c.vel[0]:+.2f}  vy {c.vel[1]:+.2f}  wz {c.vel[2]:+.2f}   h {c.base[0]:.2f}  roll {c.base[1]:+.2f}  pitch {c.base[2]:+.2f}",
            f"act  vx {ctx.lin_vel_h[0]:+.2f}  vy {ctx.lin_vel_h[1]:+.2f}  wz {ctx.ang_vel_h[2]:+.2f}   "
            f"h {ctx.height:.2f}  roll {ctx.roll:+.2f}  pitch {ctx.pitch:+.2f}",
        ]
    return overlay(camera_image(world), lines)
