"""The configuration layer: typed, documented options, importable without torch.

* :mod:`~dipole_trl.configs.policy` -- :class:`PolicyConfig`, a policy's options (Table S1).
* :mod:`~dipole_trl.configs.run` -- :class:`TrainConfig` and the presets of a training run.
"""
