"""Procedural materials, dataset folders and the SVBRDF renderer."""

import logging

import numpy as np
import pytest
import torch

from matfuse_lab.data.datasets import DatasetError, FolderDataset, ProceduralDataset, augment
from matfuse_lab.data.families import DIELECTRIC_SPECULAR
from matfuse_lab.data.procedural import FAMILY_NAMES, generate, short_captions, write_sample
from matfuse_lab.evaluate import family_prompt
from matfuse_usd.model.tiling import seam_ratio
from matfuse_usd.render.svbrdf import render, sample_lighting
from matfuse_usd.textures import write_image

# Families whose structure is not aligned with the texture's edges (for those, a pattern edge
# lying exactly on the wrap skews the seam ratio without being a seam).
UNALIGNED = ("marble", "cobblestones", "leather", "soil_gravel", "plaster_concrete", "metal_plates", "terrazzo",
             "glazed_ceramic", "asphalt", "bark", "painted_metal", "rusted_metal", "carpet", "velvet", "sand", "grass",
             "moss", "rock_face")
METALS = ("metal_plates", "corrugated_metal", "painted_metal", "rusted_metal")


def test_families_and_determinism():
    assert len(FAMILY_NAMES) >= 25
    assert len({family_prompt(f) for f in FAMILY_NAMES}) == len(FAMILY_NAMES)  # a caption noun each
    a, b = generate(42, 64), generate(42, 64)
    for name, arr in a.maps.items():
        assert np.array_equal(arr, getattr(b.maps, name))
    assert a.caption == b.caption and np.array_equal(a.sketch, b.sketch)
    assert not np.array_equal(generate(43, 64).maps.diffuse, a.maps.diffuse)
    s = generate(7, 128, family="bricks")
    assert "bricks" in s.caption and s.palette.shape == (5, 3) and s.sketch.shape == (128, 128)
    assert s.renders.shape == (2, 128, 128, 3) and set(np.unique(s.sketch)) <= {0.0, 1.0}


def test_short_captions_are_the_noun_and_the_colour_and_noun_of_every_familys_captions():
    assert short_captions("rough dark grey tree bark") == ["tree bark", "dark grey tree bark"]
    assert short_captions("smooth rough light grey concrete") == ["concrete", "light grey concrete"]
    with pytest.raises(ValueError, match="no colour word"):
        short_captions("velvet")
    nouns = []
    for seed in range(0, 260, 10):
        s = generate(seed, 32, family=FAMILY_NAMES[seed // 10], renders=1)
        noun, coloured = short_captions(s.caption)
        assert s.caption.endswith(" " + coloured) and coloured.endswith(" " + noun), s.caption
        nouns.append(noun == family_prompt(s.family))
    assert sum(nouns) >= 24  # a family may word its noun two ways (plaster or concrete)


def test_specular_is_dielectric_except_on_metals():
    """Real non-metals reflect about 4 % (0.239 encoded) everywhere; metals reflect their colour."""
    for family in FAMILY_NAMES:
        speculars = [generate(seed, 64, family=family).maps.specular for seed in range(6)]
        for spec in speculars:
            assert np.isfinite(spec).all() and spec.min() >= 0 and spec.max() <= 1
        if family in METALS:
            assert any((s.max(axis=2) > 0.5).mean() > 0.05 for s in speculars), family
        else:
            assert all(np.ptp(s) == 0 and abs(s.mean() - DIELECTRIC_SPECULAR) < 0.05 for s in speculars), family


def test_roughness_follows_the_height():
    """Cavities (below their neighbourhood) are rougher than crests, in every family with relief."""
    from scipy.ndimage import uniform_filter
    from matfuse_lab.data.procedural import procedural_maps
    for family in ("bricks", "leather", "carpet", "asphalt", "sand"):
        maps, height, surface, _ = procedural_maps(5, 128, family)
        cavity = uniform_filter(height, 5, mode="wrap") - height
        excess = maps.roughness[..., 0] - np.clip(surface.roughness, 0.02, 1)
        assert np.corrcoef(cavity.ravel(), excess.ravel())[0, 1] > 0.3, family


@pytest.mark.parametrize("family", UNALIGNED)
def test_unaligned_families_tile(family):
    ratios = np.mean([[seam_ratio(a) for _, a in generate(s, 256, family=family).maps.items()]
                      for s in range(3)], axis=0)
    print(family, np.round(ratios, 2))
    assert (ratios <= 1.5).all()


def test_aligned_patterns_wrap_exactly():
    """Grid families are periodic by construction: the map equals itself rolled by one pattern period."""
    s = generate(3, 256, family="square_tiles")
    diffuse = s.maps.diffuse
    # A tile-grid of n cells repeats every 256/n texels; check the grout lattice wraps (structure, not colours).
    grout = (s.height < 0.05)
    assert np.array_equal(grout, np.roll(grout, 256 // 2, axis=1)) or np.array_equal(grout, np.roll(grout, 256 // 4, axis=1))
    assert diffuse.shape == (256, 256, 3)


def test_detail_is_not_white_noise():
    """Blurring by one texel changes normals far less than white noise would (RMSE 0.12 per the design notes)."""
    from scipy.ndimage import gaussian_filter
    errors = []
    for seed in range(8):
        n = generate(seed, 256).maps.normal
        errors.append(np.sqrt(np.mean((n - gaussian_filter(n, (1, 1, 0), mode="wrap")) ** 2)))
    print("normal RMSE of a 1 px blur", np.round(errors, 3))
    assert np.mean(errors) < 0.06


def test_write_and_read_the_official_layout(tmp_path, caplog):
    for seed in range(3):
        write_sample(generate(seed, 64), tmp_path / f"{seed:03d}")
    # Bad samples: a missing map, maps of different sizes, non-square maps.
    (tmp_path / "000" / "specular.png").unlink()
    bad_size = tmp_path / "001"
    write_image(bad_size / "normal.png", np.zeros((32, 32, 3)))
    (tmp_path / "003").mkdir()
    for name in ("diffuse", "normal", "roughness", "specular"):
        write_image(tmp_path / "003" / f"{name}.png", np.zeros((64, 32, 3)))
    with caplog.at_level(logging.WARNING):
        ds = FolderDataset(tmp_path)
    assert len(ds) == 1
    messages = caplog.text
    assert "000" in messages and "no specular map" in messages
    assert "001" in messages and "one resolution" in messages
    assert "003" in messages and "not square" in messages
    item = ds[0]
    assert item["maps"].shape == (12, 64, 64) and item["caption"] and item["palette"].shape == (5, 3)


def test_nothing_usable_is_a_clear_error(tmp_path):
    (tmp_path / "a").mkdir()
    with pytest.raises(DatasetError, match="no usable matfuse materials"):
        FolderDataset(tmp_path)


def test_matsynth_layout_converted_to_specular(tmp_path):
    folder = tmp_path / "m" / "gold"
    write_image(folder / "basecolor.png", np.full((16, 16, 3), [1.0, 0.8, 0.3]))
    write_image(folder / "metallic.png", np.ones((16, 16)))
    write_image(folder / "roughness.png", np.full((16, 16), 0.3))
    write_image(folder / "normal.png", np.full((16, 16, 3), [0.5, 0.5, 1.0]))
    item = FolderDataset(tmp_path / "m", layout="matsynth", flip=False)[0]
    maps = (item["maps"] + 1) / 2
    assert maps[0:3].max() < 0.01  # a metal has no diffuse
    assert torch.allclose(maps[9:12, 0, 0], torch.tensor([1.0, 0.8, 0.3]), atol=0.01)  # F0 = base colour


def test_flips_negate_the_matching_normal_component():
    item = ProceduralDataset([5], size=64)[0]
    rng = np.random.default_rng(0)
    while True:  # draw until both flips happen
        state = rng.bit_generator.state
        flips = rng.random() < 0.5, rng.random() < 0.5
        if all(flips):
            rng.bit_generator.state = state
            break
    out = augment(item, rng, crop=None)
    expected = item["maps"].flip(-1).flip(-2)
    assert torch.equal(out["maps"][3], -expected[3]) and torch.equal(out["maps"][4], -expected[4])
    assert torch.equal(out["maps"][5], expected[5]) and torch.equal(out["maps"][0:3], expected[0:3])


def flat(diffuse, specular, roughness, size=32):
    maps = torch.zeros(1, 12, size, size)
    maps[:, 0:3] = diffuse * 2 - 1
    maps[:, 3:6] = torch.tensor([0.0, 0.0, 1.0]).view(1, 3, 1, 1)
    maps[:, 6:9] = roughness * 2 - 1
    maps[:, 9:12] = specular * 2 - 1
    return maps


def test_renderer_lambert_and_highlight():
    light, view = torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[0.0, 0.0, 2.0]])
    white = render(flat(1.0, 0.0, 0.9), light, view, intensity=4.0)
    grey = render(flat(0.5, 0.0, 0.9), light, view, intensity=4.0)
    assert (white > grey).all() and white[0, :, 16, 16].mean() > 0.5  # brighter albedo, centre lit
    assert white[0, 0, 16, 16] > white[0, 0, 0, 0]  # falls off away from the light
    # The specular configuration puts the highlight at the mirror point: light mirrored around the view.
    light, view, power = sample_lighting(1, torch.Generator().manual_seed(3), specular=True)
    shiny = render(flat(0.1, 0.9, 0.1, 64), light, view, power)
    y, x = np.unravel_index(shiny[0].mean(0).argmax().item(), (64, 64))
    mirror = (light[0, :2] * view[0, 2] + view[0, :2] * light[0, 2]) / (light[0, 2] + view[0, 2])
    assert abs((x + 0.5) / 32 - 1 - mirror[0]) < 0.2 and abs(1 - (y + 0.5) / 32 - mirror[1]) < 0.2


def test_renderer_is_differentiable():
    maps = flat(0.5, 0.3, 0.5).requires_grad_(True)
    light, view, power = sample_lighting(1, torch.Generator().manual_seed(0))
    render(maps, light, view, power).mean().backward()
    assert torch.isfinite(maps.grad).all() and maps.grad.abs().sum() > 0


def test_variants_do_what_their_caption_says_and_keep_the_family_layout():
    from matfuse_lab.data.families import FAMILIES
    from matfuse_lab.data.variants import VARIANTS, apply_variants, variant_rng
    rng = np.random.default_rng(3)
    base = FAMILIES["cobblestones"](rng, 64)
    wet = VARIANTS["wet"](np.random.default_rng(0), base, 64)
    assert wet.albedo.mean() < base.albedo.mean() and np.mean(wet.roughness) < 0.6 * np.mean(base.roughness)
    mossy = VARIANTS["mossy"](np.random.default_rng(0), base, 64)
    green = lambda a: float(((a[..., 1] > a[..., 0] * 1.1) & (a[..., 1] > a[..., 2] * 1.3)).mean())
    assert green(mossy.albedo) > green(base.albedo) + 0.05
    cracked = VARIANTS["cracked"](np.random.default_rng(0), base, 64)
    assert cracked.height.min() <= base.height.min() and (cracked.height < base.height - 0.1).mean() > 0.005
    # Seeds with variants keep their family, and the caption names the adjective the maps show.
    for seed in range(40):
        plain, varied = generate(seed, 64, renders=1), generate(seed, 64, renders=1, variants=True)
        assert plain.family == varied.family
        words = set(varied.caption.split())
        assert not words & {"wet", "mossy"} or not words & {"polished"}, varied.caption
    assert apply_variants(variant_rng(5), base, "cobblestones", 64).albedo.shape == (64, 64, 3)


def test_bare_metals_carry_their_published_f0_and_are_named_by_their_metal():
    from matfuse_lab.data.families.surface import METALS_F0
    from matfuse_lab.data.procedural import caption_wordings
    from matfuse_usd.maps import srgb_to_linear
    seen = {}
    for seed in range(400, 440):
        s = generate(seed, 64, family="metal_plates", renders=1)
        metal = next((m for m in METALS_F0 if f" {m} " in f" {s.caption} "), None)
        if metal and "rusty" not in s.caption:
            bare = s.maps.specular.mean(axis=2) > 0.45
            seen[metal] = np.median(srgb_to_linear(s.maps.specular)[bare], axis=0)
            assert np.median(s.maps.diffuse[bare]) < 0.06, s.caption  # a metal has (almost) no diffuse
    assert len(seen) >= 4, seen
    for metal, f0 in seen.items():
        ref = np.asarray(METALS_F0[metal])
        assert np.abs(f0 / f0.sum() - ref / ref.sum()).max() < 0.03, (metal, f0)  # its hue
        assert 0.7 < f0.sum() / ref.sum() <= 1.05, (metal, f0)  # brushing and rust dim it a little
    assert caption_wordings("brushed shiny gold metal plates") == [
        "metal plates", "gold metal plates", "metal plates, gold, brushed, shiny", "gold metal plates, brushed shiny",
        "a surface of brushed shiny gold metal plates", "brushed shiny gold sheet metal"]
