"""What a request may ask for: the bounds and choices that the USD reader, the command line and
the model share. Plain constants, so that `matfuse-usd --help` builds its parser without numpy."""

MAX_PALETTE_COLOURS = 5
DEFAULT_MAX_RESOLUTION = 4096
DEFAULT_MAX_IMAGE_PIXELS = 8192 * 8192  # the largest sketch, image or mask a request may name
MAX_EXTENT = 64.0  # model tiles across the map's side
MAX_SEED = 2**32 - 1  # torch's CPU generator keeps 32 bits of the seed: 7 and 2**32 + 7 give the same noise
MAX_GUIDANCE = 100.0
MAX_STEPS = 1000
SAMPLERS = ("ddim", "dpmpp-2m", "unipc")  # model/sampling.py has one schedule for each
PRIORS = ("on", "off")  # whether the prompt's words steer the maps with measured values (matfuse_usd/priors)
IMAGE_MODES = ("full", "embedding")  # what an image prompt conditions on: see MaterialRequest.image_mode
PHOTO_FITS = ("crop", "mirror")  # how a photo that is not square becomes one: its centre square, or mirrored out
PHOTO_GENERATED = ("normal", "roughness", "specular")  # the maps a photo material generates around its photo
# DPM-Solver++ 2M at 8 steps holds the shipped model's evaluation at 12 steps on 48 samples (palette
# dE 15.3 vs 14.1, sketch F1 0.598 vs 0.610, text 86.5 vs 88.5 %; docs/model.md), and 12 held the
# paper's DDIM-50: 8 steps are 5x fewer UNet calls than the paper's.
DEFAULT_SAMPLER, DEFAULT_STEPS = "dpmpp-2m", 8
