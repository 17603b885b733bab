"""Plain ``nn.Module``s of DIPOLE: tensors in, tensors out; each model's encoder builder.

Importing the package registers the built-in builders (``builders.py``, ``baselines.py``).
"""

from dipole_trl.modules import baselines  # noqa: F401  (registers the baselines' builders)
from dipole_trl.modules.builders import build_encoder, encoder_builder
from dipole_trl.modules.condition import ObservationEncoder
from dipole_trl.modules.diffusion import NoiseScheduler
from dipole_trl.modules.encoders import PointNetEncoder, ProprioEncoder, ResNet18Encoder
from dipole_trl.modules.fusion import ConcatFusion, ModalityDropout, SharedLatentCrossAttention
from dipole_trl.modules.normalizer import MinMaxNormalizer
from dipole_trl.modules.unet1d import ConditionalUnet1D

__all__ = [
    "ConcatFusion",
    "ConditionalUnet1D",
    "MinMaxNormalizer",
    "ModalityDropout",
    "NoiseScheduler",
    "ObservationEncoder",
    "PointNetEncoder",
    "ProprioEncoder",
    "ResNet18Encoder",
    "SharedLatentCrossAttention",
    "build_encoder",
    "encoder_builder",
]
