"""Image <-> latent codecs: ``pixel`` (no weights), ``sd-vae`` and ``taesd`` (diffusers, local weights).

``CODECS`` is what navwm's built-in plugin registers through the ``register_codecs`` hook. The
diffusers import happens only when an autoencoder is first loaded.
"""

from navwm_cli.codecs.base import Codec, CodecError, image_hw, images_from_uint8, images_to_uint8
from navwm_cli.codecs.cache import LatentCache
from navwm_cli.codecs.pixel import PixelCodec, PixelCodecConfig, depth_to_unit, unit_to_depth
from navwm_cli.codecs.vae import SDVAECodec, TAESDCodec, TAESDCodecConfig, VAECodecConfig

CODECS = [PixelCodec, SDVAECodec, TAESDCodec]

__all__ = [
    "CODECS",
    "Codec",
    "CodecError",
    "LatentCache",
    "PixelCodec",
    "PixelCodecConfig",
    "SDVAECodec",
    "TAESDCodec",
    "TAESDCodecConfig",
    "VAECodecConfig",
    "depth_to_unit",
    "image_hw",
    "images_from_uint8",
    "images_to_uint8",
    "unit_to_depth",
]
