"""MDP terms of the LLC (and HLC): commands, observations, rewards, terminations, randomisation.

Terms are small functions of a :class:`pake.mdp.context.StepContext` — the quantities of one
control step expressed in the heading frame — so each can be tested on hand-built states.
"""
