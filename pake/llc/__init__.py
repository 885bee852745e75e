"""The low-level imitation controller (LLC): its gymnasium env and PPO training pieces."""
