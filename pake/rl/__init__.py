"""RL plumbing shared by the LLC and HLC: batched vector env, asymmetric actor-critic, callbacks."""
