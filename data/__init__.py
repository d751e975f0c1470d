"""The packaged defaults, installed as ``lowg.pipeline.data`` (pyproject.toml maps this
folder): ``rig.toml``, the default rig config, and ``day/``, the small simulated demo day.
No code."""
