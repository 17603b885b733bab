"""Plain ``nn.Module``s of DIPOLE: tensors in, tensors out."""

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
]
