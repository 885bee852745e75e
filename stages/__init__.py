"""Pipeline stages: each wires building blocks from ``pake`` into one artifact-producing step."""
