"""The VQ trainer's metal tints: other colours for a batch's metals, a dielectric's specular untouched."""

import numpy as np
import pytest
import torch

from matfuse_lab.data.families.surface import DIELECTRIC_SPECULAR, METALS_F0
from matfuse_lab.train.config import VQTrainConfig
from matfuse_lab.train.data import any_hues, measured_hues, measured_metal_hues, tint_speculars
from matfuse_usd.maps import linear_to_srgb, srgb_to_linear


def steels_and_dielectrics() -> torch.Tensor:
    """(8, 12, 4, 4) packed maps: four bare steels, four dielectrics."""
    steel = linear_to_srgb(np.float32(METALS_F0["steel"]))
    maps = torch.zeros(8, 12, 4, 4)
    maps[:4, 9:12] = torch.from_numpy(steel * 2 - 1)[:, None, None]
    maps[4:, 9:12] = DIELECTRIC_SPECULAR * 2 - 1
    return maps


def linear_speculars(maps: torch.Tensor) -> np.ndarray:
    """(B, 12, H, W) packed -> (B, 3) the top-left pixel's linear specular."""
    return srgb_to_linear((maps[:, 9:12, 0, 0].numpy() + 1) / 2)


def test_specular_tints_recolour_metals_only_at_their_brightness(tmp_path):
    maps = steels_and_dielectrics()
    gen = torch.Generator().manual_seed(0)
    assert torch.equal(tint_speculars(maps, 0.0, gen), maps)
    tinted = tint_speculars(maps, 1.0, gen)
    assert torch.equal(tinted[:, :9], maps[:, :9])  # the other maps as they were
    torch.testing.assert_close(tinted[4:], maps[4:], atol=1e-3, rtol=0)  # a dielectric keeps its 0.04
    colours = linear_speculars(tinted[:4])  # (4 samples, RGB)
    assert len({tuple(c.round(3)) for c in colours}) == 4  # each steel its own tint ...
    assert (colours.max(axis=1) - colours.min(axis=1)).min() > 0.05  # ... a hue, where steel is nearly grey
    np.testing.assert_allclose(colours.mean(axis=1), np.mean(METALS_F0["steel"]), atol=0.01)  # as bright
    dark = torch.full((2, 12, 4, 4), float(linear_to_srgb(np.float32(0.1))) * 2 - 1)  # a weathered metal's F0
    dark_colours = linear_speculars(tint_speculars(dark, 1.0, gen))
    assert (dark_colours.max(axis=1) - dark_colours.min(axis=1)).min() > 0.01  # tinted too (0.04-0.5 ramp: < 0.0092)
    with pytest.raises(ValueError, match="specular_tints"):
        VQTrainConfig(out=str(tmp_path), specular_tints=2)


def test_measured_hues_reach_gold_and_copper_from_a_grey_steel():
    hues = measured_metal_hues()
    assert hues.shape == (32, 3)
    torch.testing.assert_close(hues.mean(dim=1), torch.ones(32))
    maps = steels_and_dielectrics().repeat(64, 1, 1, 1)  # 256 steels and dielectrics
    tinted = tint_speculars(maps, 1.0, torch.Generator().manual_seed(0), hues=measured_hues)
    metal = tinted.reshape(64, 8, 12, 4, 4)[:, :4].reshape(256, 12, 4, 4)
    torch.testing.assert_close(tinted.reshape(64, 8, 12, 4, 4)[:, 4:], maps.reshape(64, 8, 12, 4, 4)[:, 4:],
                               atol=1e-3, rtol=0)  # dielectrics as they were
    colours = linear_speculars(metal)  # (256, RGB)
    blue_over_red = colours[:, 2] / colours[:, 0]
    # Gold's F0 blue is 0.31 of its red (copper 0.56); a gain of 1 +- 0.35 around steel stops at 0.48.
    assert (blue_over_red < 0.31).mean() > 0.03
    gain = linear_speculars(tint_speculars(maps, 1.0, torch.Generator().manual_seed(0)))
    assert (gain[:, 2] / gain[:, 0]).min() > 0.45
    assert (np.ptp(colours, axis=1) < 0.03).mean() > 0.2  # and the many grey metals stay near grey
    brightness = colours.mean(axis=1)  # kept, but where a saturated hue's channel clips at 1 (anodised red)
    assert np.median(brightness) == pytest.approx(np.mean(METALS_F0["steel"]), abs=0.005)
    assert brightness.max() < np.mean(METALS_F0["steel"]) + 0.005


def test_any_hues_span_the_chroma_plane_up_to_a_scan_gold():
    hues = any_hues(4096, torch.Generator().manual_seed(0))
    torch.testing.assert_close(hues.mean(dim=1), torch.ones(4096))
    assert hues.min() >= -1e-6  # no channel below black
    assert {int(i) for i in hues.argmax(dim=1)} == {0, 1, 2}  # reds, greens and blues
    # A scan's gold (its specular's hue 1.91 1.08 0.01) is near full saturation, far beyond the database's.
    assert ((hues[:, 2] / hues[:, 0] < 0.05) & (hues[:, 0] > hues[:, 1])).float().mean() > 0.01
    maps = steels_and_dielectrics()
    tinted = tint_speculars(maps, 1.0, torch.Generator().manual_seed(0), hues=any_hues)
    torch.testing.assert_close(tinted[4:], maps[4:], atol=1e-3, rtol=0)
    assert np.ptp(linear_speculars(tinted[:4]), axis=1).min() > 0.01
