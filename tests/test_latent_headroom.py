"""``pake latent-headroom``: the system at constant latents, and the best-of-K pick per episode."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pake.errors import PakeError
from pake.eval.latent_headroom import best_of, draw_group
from pake.hlc.env import LATENT_SCALE
from pake.hlc.latent_search import LATENT_MARGIN, draw_latents
from stages import latent_headroom
from stages.latent_headroom import HeadroomSettings


def _rec(episode: int, pos: float, fell: bool = False) -> dict:
    return {"episode": episode, "ee_pos": pos, "ee_ori": 10 * pos, "fell": fell, "success": not fell and pos < 0.1}


def test_best_of_prefers_a_run_that_did_not_fall_then_the_least_position_error():
    a = [_rec(0, 0.02, fell=True), _rec(1, 0.30)]
    b = [_rec(0, 0.08), _rec(1, 0.05)]
    s = best_of([a, b])
    # episode 0: b (a fell, although its error was smaller); episode 1: b (0.05 < 0.30)
    assert s["fall_rate"] == 0.0 and s["ee_pos"] == pytest.approx((0.08 + 0.05) / 2)
    assert s["ee_ori"] == pytest.approx((0.8 + 0.5) / 2) and s["success_rate"] == 1.0
    with pytest.raises(ValueError, match="same episodes"):
        best_of([a, [_rec(1, 0.1), _rec(0, 0.1)]])


def test_latents_are_a_pure_function_of_seed_and_group_inside_the_hlcs_range():
    z = draw_group(7, 0, 3, 0.3, 12, LATENT_SCALE)
    assert z.shape == (3, 12) and np.array_equal(z, draw_group(7, 0, 3, 0.3, 12, LATENT_SCALE))
    assert not np.array_equal(z, draw_group(7, 1, 3, 0.3, 12, LATENT_SCALE))  # each group its own draws
    # Not episode 2's velocity stream (seed, 2, 1) (pake/eval/episodes.py): a namespace of their own.
    episode_stream = draw_latents(np.random.default_rng((7, 2, 1)), 3, 0.3, 12, LATENT_SCALE)
    assert not np.array_equal(draw_group(7, 1, 3, 0.3, 12, LATENT_SCALE), episode_stream)
    wide = draw_group(7, 0, 50, 5.0, 12, LATENT_SCALE)
    assert np.abs(wide).max() == pytest.approx(LATENT_MARGIN * LATENT_SCALE)  # clipped, never at ±λ


def test_a_zero_latent_reproduces_z0_and_another_moves_the_episodes(smoke_stack, tmp_path):
    """The runs at a constant latent are the z = 0 method's with z replaced: a latent of zeros
    gives z = 0's records exactly; the written summary holds each run and the picks."""
    cfg = HeadroomSettings(episodes=2, latents=1, control_std=1e-12, workers=1, out_dir=tmp_path / "out")
    lines: list[str] = []
    res = latent_headroom.run(smoke_stack.hlc.id, smoke_stack.root, cfg, lines.append)
    control, latents = res["groups"]["control"], res["groups"]["latents"]
    assert control["alone"][0] == res["z0"]  # std 1e-12: z = 0 to the decoder's float32
    assert latents["alone"][0] != res["z0"]
    written = json.loads((tmp_path / "out" / "latent_headroom.json").read_text())
    assert written["z0"] == res["z0"] and written["hlc"] == smoke_stack.hlc.id and written["code_version"]
    md = (tmp_path / "out" / "latent_headroom.md").read_text()
    assert "best of 1 per episode" in md and len(lines) == 3
    with pytest.raises(PakeError, match="--latents 0: expected at least 1"):
        latent_headroom.run(smoke_stack.hlc.id, smoke_stack.root, HeadroomSettings(latents=0), lines.append)
