"""Artifact store: manifests, deterministic ids, atomic writes, input validation."""

from pake.artifacts.store import Artifact, ArtifactBuilder, ArtifactStore, artifact_id, code_version

__all__ = ["Artifact", "ArtifactBuilder", "ArtifactStore", "artifact_id", "code_version"]
