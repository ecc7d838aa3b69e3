"""The decomposed Gaussian avatar (face, hands, body, cloth), its posing, rendering and files."""

from .model import AvatarConfig, GaussianAvatar
from .render import PosedGaussians, RenderOutput, render
from .template import PARTS, AvatarTemplate, template_from_body

__all__ = [
    "PARTS",
    "AvatarConfig",
    "AvatarTemplate",
    "GaussianAvatar",
    "PosedGaussians",
    "RenderOutput",
    "render",
    "template_from_body",
]
