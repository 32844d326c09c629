"""What words say about a material, from measured data: a prompt's material, colours and finish
(`read_prompt`), the palette it implies (`implied_palette`), and the maps made to agree with it
(`apply_reading`: a metal's measured F0, a dielectric's grey one, the finish's roughness)."""

from .maps import apply_reading
from .reading import IMPLIED_PALETTE_STRENGTH, PromptReading, implied_palette, read_prompt

# Part of every request's hash with priors on: raise it when the tables or the rules change what is made.
PRIORS_VERSION = 1

__all__ = ["IMPLIED_PALETTE_STRENGTH", "PRIORS_VERSION", "PromptReading", "apply_reading", "implied_palette", "read_prompt"]
