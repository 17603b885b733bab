"""dipole_trl: DIPOLE for TorchRL."""

from dipole_trl import keys

__all__ = ["keys"]
__version__ = "0.1.0"
