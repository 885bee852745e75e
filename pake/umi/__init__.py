"""Umi-on-Legs (Ha et al. 2024) as a baseline: one end-to-end PPO policy on all 18 joints that
tracks EE trajectories in the heading frame H, with no velocity command (docs/baselines.md)."""
