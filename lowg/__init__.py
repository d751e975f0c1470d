"""lowg: the nightly tuning of a low-gravity test rig's constant-tension controller.

The one name lowg installs. Its rooms are the repository's top-level folders, mapped here
by the build (pyproject.toml ``[tool.setuptools.package-dir]``): :mod:`lowg.rig`
(physics, controllers, simulator, recordings), :mod:`lowg.identify`, :mod:`lowg.tune`,
:mod:`lowg.reports` and :mod:`lowg.pipeline` (the command line and the nightly job).
"""
