import os

import numpy as np
import OpenImageIO as oiio
import pytest

from matfuse_usd.maps import MAP_NAMES
from matfuse_usd.textures import TextureError, find_map_files, read_image, read_maps, write_image, write_maps

from .test_maps import random_maps


@pytest.mark.parametrize("fmt,ext,tol", [("png8", "png", 0.5 / 255 + 1e-6), ("png16", "png", 0.5 / 65535 + 1e-6),
                                         ("exr", "exr", 1e-3)])
def test_round_trip_every_format(tmp_path, fmt, ext, tol):
    maps = random_maps(np.random.default_rng(1), 32)
    files = write_maps(maps, tmp_path, "mat", fmt)
    assert sorted(files) == sorted(MAP_NAMES)
    assert files["roughness"].name == f"mat_roughness.{ext}"
    assert read_image(files["roughness"]).shape == (32, 32, 1)  # grey stays one channel
    back = read_maps(files)
    for name, arr in maps.items():
        np.testing.assert_allclose(getattr(back, name), arr, atol=tol)
    spec = oiio.ImageInput.open(str(files["diffuse"])).spec()
    assert spec.format == {"png8": oiio.UINT8, "png16": oiio.UINT16, "exr": oiio.HALF}[fmt]


@pytest.mark.parametrize("ext", ["jpg", "tif"])
def test_reads_other_formats(tmp_path, ext):
    pixels = np.tile(np.linspace(0, 1, 16, dtype=np.float32)[None, :, None], (16, 1, 3))
    path = tmp_path / f"ramp.{ext}"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(16, 16, 3, "uint8"))
    out.write_image(pixels)
    out.close()
    np.testing.assert_allclose(read_image(path), pixels, atol=0.03 if ext == "jpg" else 0.5 / 255 + 1e-6)


def test_write_is_atomic_and_leaves_no_temporaries(tmp_path):
    target = tmp_path / "a.png"
    write_image(target, np.zeros((8, 8, 3)))
    before = target.read_bytes()
    with pytest.raises(Exception):
        write_image(target, np.zeros((8, 8, 7, 2)))  # not an image: fails before the rename
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["a.png"]


def test_unreadable_and_missing_maps_name_the_file(tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(TextureError, match="broken.png"):
        read_image(bad)
    write_image(tmp_path / "diffuse.png", np.zeros((8, 8, 3)))
    with pytest.raises(TextureError, match="no normal map"):
        find_map_files(tmp_path)


def test_maps_of_different_sizes_are_refused(tmp_path):
    for name in MAP_NAMES:
        write_image(tmp_path / f"{name}.png", np.zeros((16 if name == "normal" else 8,) * 2 + (3,)))
    with pytest.raises(TextureError, match="one resolution"):
        read_maps(tmp_path)


def test_a_photo_reads_as_srgb_rgb_whatever_its_channels_and_depth(tmp_path):
    from matfuse_usd.maps import linear_to_srgb
    from matfuse_usd.textures import read_colour_image
    grey_alpha = write_image(tmp_path / "ga.png", np.dstack([np.full((8, 8), 0.5), np.zeros((8, 8))]), fmt="png16")
    assert np.allclose(read_colour_image(grey_alpha), 0.5, atol=1e-4)  # grey to RGB, alpha dropped (not multiplied in)
    assert read_colour_image(grey_alpha).shape == (8, 8, 3)
    linear = np.full((8, 8, 4), [0.2, 0.5, 2.0, 1.0], np.float32)  # scene-linear, over 1 in blue
    exr = write_image(tmp_path / "photo.exr", linear, fmt="exr")
    assert np.allclose(read_colour_image(exr), linear_to_srgb(np.minimum(read_image(exr)[..., :3], 1)), atol=1e-6)


def test_replacing_leaves_the_old_file_when_the_write_fails(tmp_path):
    from matfuse_usd.textures import replacing
    target = tmp_path / "report.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with replacing(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    with replacing(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_a_photo_with_alpha_keeps_its_colour(tmp_path):
    """PNG stores colour beside its alpha; OpenImageIO multiplies it in unless told not to, which
    turned alpha 0 black and alpha 128 half as bright."""
    from PIL import Image

    from matfuse_usd.textures import read_colour_image
    rgba = np.zeros((4, 4, 4), np.uint8)
    rgba[..., :3] = (200, 50, 25)
    rgba[:2, :, 3], rgba[2:, :, 3] = 0, 128
    Image.fromarray(rgba, "RGBA").save(tmp_path / "photo.png")
    np.testing.assert_allclose(read_colour_image(tmp_path / "photo.png") * 255, np.broadcast_to((200, 50, 25), (4, 4, 3)),
                               atol=0.01)


def test_an_image_of_many_channels_is_read_as_rgba_and_map_folders_keep_the_pixel_cap(tmp_path):
    """An EXR of hundreds of channels costs what RGBA does; import-maps and export refuse a map
    over --max-image-pixels before decoding it."""
    from matfuse_usd.delivery.export import export_library
    from matfuse_usd.errors import RequestError
    spec = oiio.ImageSpec(32, 32, 300, "half")
    out = oiio.ImageOutput.create(str(tmp_path / "many.exr"))
    out.open(str(tmp_path / "many.exr"), spec)
    out.write_image(np.ones((32, 32, 300), np.float16))
    out.close()
    assert read_image(tmp_path / "many.exr").shape == (32, 32, 4)
    maps = tmp_path / "maps"
    for name in ("diffuse", "normal", "roughness", "specular"):
        write_image(maps / f"{name}.png", np.full((40, 40, 3), 0.5, np.float32))
    with pytest.raises(RequestError, match="40x40, above the cap of 1000 pixels"):
        export_library(maps, tmp_path / "lib", max_pixels=1000)
    assert not (tmp_path / "lib").exists()


def test_a_folder_with_two_files_for_one_map_is_refused_naming_them(tmp_path):
    for name in ("diffuse", "normal", "roughness", "specular"):
        write_image(tmp_path / f"{name}.png", np.full((8, 8, 3), 0.5, np.float32))
    write_image(tmp_path / "diffuse.exr", np.full((8, 8, 3), 0.5, np.float32), fmt="exr")
    with pytest.raises(TextureError, match="2 diffuse maps \\(diffuse.exr, diffuse.png\\); keep one"):
        find_map_files(tmp_path)
