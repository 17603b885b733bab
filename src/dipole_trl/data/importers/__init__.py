"""Importers of foreign demonstration formats into dipole_trl datasets, one format a file.

* :func:`import_zarr` (``zarr.py``): Diffusion Policy / DP3 zarr stores,
  ``python -m dipole_trl.data.import_zarr SRC DST``.
* :func:`import_robomimic` (``robomimic.py``): ``python -m dipole_trl.data.import_robomimic
  SRC.hdf5 DST [--cameras agentview] [--proprio robot0_eef_pos,...]``; the HDF5 file is
  read and checked by ``robomimic_layout.py``.
* :func:`import_lerobot` (``lerobot.py``): ``python -m dipole_trl.data.import_lerobot
  SRC_DIR DST [--map observation.images.front=rgb,observation.state=proprio,...]``; the
  dataset's files (v2.1, v3.0) are read and checked by ``lerobot_layout.py``.
* :func:`check_policy_inputs` (``episode.py``): refuses a dataset that lacks what a policy
  reads (an RGB-only import for a point-cloud model), naming both.

All write through :class:`~dipole_trl.data.DemonstrationWriter` (atomic episodes, an
interrupted import resumes) after checking every episode; robomimic and LeRobot turn camera
frames into the policy's image and point cloud with the same
:class:`~dipole_trl.transforms.CameraPipeline` as the deployment runner and need the
``data`` extra: ``pip install -e ".[data]"`` (h5py, pyarrow, av, opencv-python-headless).
``docs/data.md`` has one section per format.
"""

from dipole_trl.data.importers.episode import (
    DatasetImportError,
    check_policy_inputs,
    make_episode,
)
from dipole_trl.data.importers.lerobot import import_lerobot
from dipole_trl.data.importers.robomimic import import_robomimic
from dipole_trl.data.importers.zarr import ZarrImportError, import_zarr

__all__ = [
    "DatasetImportError",
    "ZarrImportError",
    "check_policy_inputs",
    "import_lerobot",
    "import_robomimic",
    "import_zarr",
    "make_episode",
]
