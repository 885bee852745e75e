"""pake — building blocks of the PAKE pipeline (robot spec, kinematics, artifacts, ...).

Stages (``stages/``) orchestrate these blocks; the CLI (``pake_cli/``) exposes the stages.
"""

__version__ = "0.1.0"
