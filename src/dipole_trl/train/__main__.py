"""``python -m dipole_trl.train``: the training job's command line (:mod:`dipole_trl.train.cli`)."""

from dipole_trl.train.cli import main

if __name__ == "__main__":
    main()
