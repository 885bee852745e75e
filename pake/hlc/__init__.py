"""The high-level controller (HLC): EE target trajectories and acting in the KNF latent space."""
