"""The SVBRDF renderer: rendering loss, dataset renders, flat previews."""

from .svbrdf import render, render_maps, sample_lighting, preview_lighting  # noqa: F401
