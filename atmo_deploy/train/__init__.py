"""atmo_deploy.train: ``atmo-train``, domain-randomised PPO for morpho-transition on MuJoCo.

Public surface: :func:`atmo_deploy.train.runner.train`, :class:`atmo_deploy.train.env.AtmoEnv`,
:func:`atmo_deploy.train.evaluate.evaluate` (also used by ``atmo-bench``) and
:class:`atmo_deploy.train.config.TrainConfig`. See docs/training.md.
"""
