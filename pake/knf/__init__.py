"""The Kinematic Normalizing Flow (paper Sec. III-B.2): model, normalisation, training pieces,
decoding and refinement."""

from pake.knf.decode import Knf, draw_latent
from pake.knf.flow import KnfFlow
from pake.knf.normalize import Normalizer, check_poses

__all__ = ["Knf", "KnfFlow", "Normalizer", "check_poses", "draw_latent"]
