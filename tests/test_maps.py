import numpy as np
import pytest

from matfuse_usd.maps import MaterialMaps, linear_to_srgb, srgb_to_linear


def random_maps(rng, size=16):
    return MaterialMaps(diffuse=rng.random((size, size, 3)), normal=rng.random((size, size, 3)),
                        roughness=rng.random((size, size, 1)), specular=rng.random((size, size, 3)))


def test_packed_round_trip_and_channel_order():
    maps = random_maps(np.random.default_rng(0))
    packed = maps.to_packed()
    assert packed.shape == (12, 16, 16) and packed.dtype == np.float32
    assert packed.min() >= -1 and packed.max() <= 1
    np.testing.assert_allclose(packed[0:3], maps.diffuse.transpose(2, 0, 1) * 2 - 1, atol=1e-6)
    np.testing.assert_allclose(packed[3:6], maps.normal.transpose(2, 0, 1) * 2 - 1, atol=1e-6)
    for c in (6, 7, 8):  # roughness repeated, as the official data loader does
        np.testing.assert_allclose(packed[c], maps.roughness[..., 0] * 2 - 1, atol=1e-6)
    np.testing.assert_allclose(packed[9:12], maps.specular.transpose(2, 0, 1) * 2 - 1, atol=1e-6)
    back = MaterialMaps.from_packed(packed)
    for name, arr in maps.items():
        np.testing.assert_allclose(getattr(back, name), arr, atol=1e-6)


def test_from_packed_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    maps = MaterialMaps.from_packed(torch.zeros(12, 8, 8))
    assert maps.roughness.shape == (8, 8, 1) and np.allclose(maps.diffuse, 0.5)


def test_invalid_maps_are_refused():
    ok = np.zeros((8, 8, 3))
    with pytest.raises(ValueError, match="one resolution"):
        MaterialMaps(diffuse=ok, normal=np.zeros((4, 4, 3)), roughness=np.zeros((8, 8, 1)), specular=ok)
    with pytest.raises(ValueError, match="NaN"):
        MaterialMaps(diffuse=np.full((8, 8, 3), np.nan), normal=ok, roughness=ok[..., :1], specular=ok)
    with pytest.raises(ValueError, match="channels"):
        MaterialMaps(diffuse=np.zeros((8, 8, 2)), normal=ok, roughness=ok[..., :1], specular=ok)


def test_grey_maps_are_normalised():
    ok = np.zeros((8, 8, 3))
    maps = MaterialMaps(diffuse=np.zeros((8, 8)), normal=ok, roughness=np.full((8, 8, 3), 0.3), specular=ok)
    assert maps.diffuse.shape == (8, 8, 3) and maps.roughness.shape == (8, 8, 1)


def test_srgb_transfer_round_trip():
    x = np.linspace(0, 1, 101, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-5)
    assert abs(float(srgb_to_linear(np.float32(0.5))) - 0.21404) < 1e-4


def test_metallic_conversion_dielectric_and_metal():
    size = (4, 4, 3)
    grey = np.full((4, 4, 1), 0.5)
    # A dielectric: F0 = 0.04 (sRGB ~0.22) with a red diffuse stays non-metal with its colour.
    f0 = float(linear_to_srgb(np.float32(0.04)))
    red = np.broadcast_to(np.array([0.8, 0.1, 0.1]), size)
    base, metallic, rough = MaterialMaps(diffuse=red, normal=np.full(size, 0.5), roughness=grey,
                                         specular=np.full(size, f0)).to_metallic_roughness()
    assert metallic.max() < 0.05
    np.testing.assert_allclose(base, red, atol=0.05)
    np.testing.assert_allclose(rough, grey)
    # Gold: black diffuse, coloured specular -> metal with the specular colour as base colour.
    gold = np.broadcast_to(np.array([1.0, 0.86, 0.57]), size)
    base, metallic, _ = MaterialMaps(diffuse=np.zeros(size), normal=np.full(size, 0.5), roughness=grey,
                                     specular=gold).to_metallic_roughness()
    assert metallic.min() > 0.95
    np.testing.assert_allclose(base, gold, atol=0.03)
