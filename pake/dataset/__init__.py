"""The partial kinematic dataset (paper Sec. III-B.1): sampling and the zarr shard layout."""
