"""DIPOLE, offline: demonstrations -> training -> evaluation in simulation.

Usage::

    # the README's main command: generate demos, train, evaluate (2-core CPU, ~30 min)
    python recipes/offline_dipole.py --preset quick --task close_box --level L0 --out runs/quick

    # the whole pipeline in about a minute (tests)
    python recipes/offline_dipole.py --preset smoke --out runs/smoke

    # the paper's Table S1 (GPU), a baseline or an ablation a flag away
    python recipes/offline_dipole.py --preset paper --task pick_butter --level L2 --device cuda
    python recipes/offline_dipole.py --preset paper --model rgb_resnet18

    # continue an interrupted run exactly where its last checkpoint left it
    python recipes/offline_dipole.py --preset quick --out runs/quick --resume

    # data-parallel training (gloo on CPU, NCCL on GPUs), rank 0 logs and saves
    torchrun --nproc_per_node=2 recipes/offline_dipole.py --preset smoke --out runs/ddp

The job is :func:`dipole_trl.train.train` (``python -m dipole_trl.train`` is the same
command); its flags, presets and outputs are documented there and in ``--help``.
"""

import sys

from dipole_trl.train import main

if __name__ == "__main__":
    main(sys.argv[1:], prog="offline_dipole")
