"""Questions asked of a trained policy, of its demonstrations and of the benchmark's experts.

Each module is a command (``python -m dipole_trl.diagnostics.<name> --help``) that prints a
markdown table:

- :mod:`~dipole_trl.diagnostics.chunks`: how far the policy's chunks land from its own
  demonstrations, per sampler (has the network learned, or does the sampler lose it?);
- :mod:`~dipole_trl.diagnostics.cue_swap`: which input steers the policy (its chunk when one
  cue comes from another demonstration);
- :mod:`~dipole_trl.diagnostics.trace_rollouts`: the policy closed loop on its own
  demonstrations' layouts (can it reproduce what it was trained on?);
- :mod:`~dipole_trl.diagnostics.dart_expert`: the scripted expert under DART noise (when its
  approach ends, whether it still succeeds: how ``--dart-noise`` / ``--dart-steps`` are chosen);
- :mod:`~dipole_trl.diagnostics.metaworld_experts`: MetaWorld's scripted policies and blind
  replay per task, level and split (does a task measure perception?).

:mod:`~dipole_trl.diagnostics.inputs` holds what the checkpoint diagnostics share.
"""
