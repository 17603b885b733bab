"""The configuration layer: typed, documented options, importable without torch.

* :mod:`~dipole_trl.configs.encoders` -- the model registry: one small class per model
  with its observation encoder's own options (its builder is registered beside the
  networks, :mod:`dipole_trl.modules.builders`).
* :mod:`~dipole_trl.configs.policy` -- :class:`PolicyConfig`: the options every model
  shares, and the model's class held whole (the paper's Table S1).
* :mod:`~dipole_trl.configs.run` -- :class:`TrainConfig` and the presets of a training run.
* :mod:`~dipole_trl.configs.errors` -- :class:`ConfigError`, which names the field.
"""
