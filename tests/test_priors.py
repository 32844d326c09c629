"""What the prompt's words say (matfuse_usd/priors): the reader on phrasings as artists type them,
the specular invariants on made-up and tiny-model maps, and the request path through USD."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from matfuse_usd.maps import MaterialMaps, srgb_to_linear
from matfuse_usd.model.pipeline import MatFusePipeline
from matfuse_usd.priors import IMPLIED_PALETTE_STRENGTH, apply_reading, implied_palette, read_prompt
from matfuse_usd.priors.lexicon import database
from matfuse_usd.request import MaterialRequest, RequestError

from .conftest import FIXTURES, REPO

# prompt: (material entry or noun, metal?, partly bare?, main colour word or None)
READINGS = {
    "polished gold": ("Gold", True, False, None),
    "gold leaf": ("Gold", True, False, None),
    "gold metal plates": ("Gold", True, False, None),
    "gold fabric": ("fabric", False, False, "gold"),
    "copper sheet": ("Copper", True, False, None),
    "stainless": ("Stainless Steel", True, False, None),
    "brushed stainless steel": ("Stainless Steel", True, False, None),
    "metal plates": ("Stainless Steel", True, False, None),
    "cast iron": ("Iron", True, False, None),
    "galvanized steel corrugated sheet": ("Zinc", True, False, None),
    "rusty metal sheet": ("Stainless Steel", True, True, None),
    "green painted metal": ("Stainless Steel", True, True, "green"),
    "tarnished silver": ("Silver", True, True, None),
    "tire rubber": ("Tire", False, False, None),
    "sandstone": ("sandstone", False, False, None),
    "beach sand": ("Sand", False, False, None),
    "terracotta roof tiles": ("Terracotta", False, False, None),
    "orange terracotta tiles": ("Terracotta", False, False, "orange"),
    "snow": ("Snow", False, False, None),
    "weathered red brick wall with white mortar": ("Brick", False, False, "red"),
    "worn red bricks with grey mortar": ("Brick", False, False, "red"),
    "Bricks, RED, old": ("Brick", False, False, "red"),
    "white plaster": ("plaster", False, False, "white"),
    "light gray concrete": ("Concrete", False, False, "light grey"),
    "dark blue velvet": ("velvet", False, False, "dark blue"),
    "brown leather": ("leather", False, False, "brown"),
    "red": (None, None, False, "red"),
}


@pytest.mark.parametrize("prompt", READINGS)
def test_the_reader_finds_material_kind_and_colour(prompt):
    material, metal, partial, colour = READINGS[prompt]
    reading = read_prompt(prompt)
    assert (reading.material.name if reading.material else None) == material, reading.words
    assert reading.metal is metal and reading.partial_metal is partial
    main = [c for c in reading.colours if c.main]
    assert (main[0].name if main else None) == colour, reading.colours


def test_finish_words_set_the_roughness_range_and_unknown_words_change_nothing():
    assert read_prompt("polished gold").roughness == (0.03, 0.15)
    assert read_prompt("matte plastic").roughness == (0.6, 0.9)
    assert read_prompt("brushed steel").roughness == (0.25, 0.45)
    wet = read_prompt("wet cobblestones").roughness
    assert wet[1] <= 0.2
    assert read_prompt("weathered matte brick").roughness == pytest.approx((0.7, 1.0))  # wear: rougher
    assert read_prompt("brick").roughness is None and read_prompt("steel").roughness is None  # no finish named
    odd = read_prompt("gold with zorblax frobnicated")
    assert odd.unknown == ("zorblax", "frobnicated")
    assert odd.material == read_prompt("gold").material
    nothing = read_prompt("zorblax")
    assert not nothing.changes_anything and nothing.summary() == "nothing known (not known: zorblax)"


def test_measured_values_come_from_the_vendored_database():
    shipped = {m["name"]: m for m in json.loads(
        (REPO / "matfuse_usd/priors/data/physically_based.json").read_text())["materials"]}
    source = {m["name"]: m for m in json.loads((FIXTURES / "physically-based/materials.json").read_text())["data"]}
    assert shipped.keys() == source.keys() and len(shipped) == 110
    gold = read_prompt("polished gold").material
    linear = next(c["color"] for c in source["Gold"]["color"] if c["colorSpace"] == "srgb-linear")
    assert gold.f0 == tuple(min(c, 1.0) for c in linear)
    snow = database()["Snow"]
    assert snow.f0[0] == pytest.approx(((1.3098 - 1) / (1.3098 + 1)) ** 2)  # F0 from the IOR
    assert read_prompt("polished gold").summary().startswith("metal (Gold), F0 (1.00, 0.77, 0.31), roughness 0.03-0.15")


def test_the_implied_palette_puts_colour_words_before_the_nouns_albedo():
    red_brick, brick = implied_palette(read_prompt("red brick")), implied_palette(read_prompt("brick"))
    assert len(red_brick) == 3 and red_brick != brick
    r, g, b = red_brick[0]
    assert r > 2 * g and r > 2 * b  # red, held to a colour a brick can have
    mortar = implied_palette(read_prompt("red bricks with white mortar"))
    assert len(mortar) == 4 and min(mortar[3]) > 0.75  # the mortar's colour after the bricks' shades
    dark, plain = implied_palette(read_prompt("dark green velvet")), implied_palette(read_prompt("green velvet"))
    assert sum(dark[0]) < sum(plain[0])
    assert implied_palette(read_prompt("sandstone")) == ()  # no measured albedo, no colour word: no palette
    gold = implied_palette(read_prompt("polished gold"))  # a bare metal's diffuse: near black, yellow
    assert max(gold[0]) < 0.35 and gold[0][0] > gold[0][2]


def test_the_reader_loads_no_torch():
    # (nor pxr, but for the package's schema registration: setup.cfg's contract checks its imports)
    code = ("import sys; from matfuse_usd.priors import read_prompt; read_prompt('polished gold').summary(); "
            "print(sorted(m for m in ('torch', 'skimage', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip() == "[]"


def made_up_maps(seed=0, size=32, metallic_half=False):
    """Maps as a model might make them: a wrong hue, a coloured specular, one half bare metal if asked."""
    rng = np.random.default_rng(seed)
    diffuse = np.clip(np.array([0.8, 0.4, 0.6]) + 0.1 * rng.standard_normal((size, size, 3)), 0, 1)
    specular = np.clip(np.array([0.5, 0.3, 0.2]) + 0.1 * rng.standard_normal((size, size, 3)), 0, 1)
    if metallic_half:
        specular[:, size // 2:] = 0.22  # dielectric grey on the right (rust), bright metal on the left
        specular[:, :size // 2] = 0.85
        diffuse[:, :size // 2] = 0.02
    normal = np.full((size, size, 3), (0.5, 0.5, 1.0))
    roughness = np.clip(0.6 + 0.2 * rng.standard_normal((size, size, 1)), 0, 1)
    return MaterialMaps(diffuse, normal, roughness, specular)


def test_a_metal_gets_its_f0_over_a_black_diffuse_and_keeps_its_structure():
    maps = made_up_maps()
    gold = apply_reading(maps, read_prompt("polished gold"))
    spec = srgb_to_linear(gold.specular)
    np.testing.assert_allclose(spec.reshape(-1, 3).mean(axis=0), database()["Gold"].f0, atol=0.04)
    assert gold.diffuse.max() == 0.0  # the specular workflow's bare metal
    generated = srgb_to_linear(maps.specular).mean(axis=2).ravel()
    assert np.corrcoef(generated, spec[..., 1].ravel())[0, 1] > 0.9  # scratches and grime kept
    assert 0.03 <= gold.roughness.min() and gold.roughness.max() <= 0.15
    assert np.corrcoef(maps.roughness.ravel(), gold.roughness.ravel())[0, 1] > 0.9  # its variation kept
    metallic = gold.to_metallic_roughness()[1]
    assert metallic.min() > 0.99  # the metallic export agrees


def test_a_dielectric_gets_a_grey_f0_from_its_ior_never_a_coloured_one():
    maps = made_up_maps()
    for prompt, entry in (("white plaster", None), ("snow", "Snow"), ("terracotta roof tiles", "Terracotta")):
        out = apply_reading(maps, read_prompt(prompt))
        spec = srgb_to_linear(out.specular)
        assert np.array_equal(spec[..., 0], spec[..., 1]) and np.array_equal(spec[..., 1], spec[..., 2])
        f0 = database()[entry].f0[0] if entry else 0.04
        np.testing.assert_allclose(spec, f0, rtol=1e-3)  # the IOR's, all over
        assert np.array_equal(out.diffuse, maps.diffuse)  # a dielectric's colour is the model's to make
        assert out.to_metallic_roughness()[1].max() == 0.0


def test_a_rusty_metal_is_metal_only_where_its_maps_show_bare_metal():
    maps = made_up_maps(metallic_half=True)
    out = apply_reading(maps, read_prompt("rusty steel"))
    spec = srgb_to_linear(out.specular)
    half = maps.resolution[1] // 2
    steel = np.asarray(database()["Stainless Steel"].f0)
    np.testing.assert_allclose(spec[:, :half].reshape(-1, 3).mean(axis=0), steel, atol=0.03)
    right = spec[:, half:]
    np.testing.assert_allclose(right, 0.04, rtol=1e-3)  # the rust stays dielectric
    assert np.array_equal(out.diffuse[:, half:], maps.diffuse[:, half:])
    metallic = out.to_metallic_roughness()[1]
    assert metallic[:, :half].min() > 0.99 and metallic[:, half:].max() == 0.0


def test_words_it_does_not_know_leave_the_maps_alone():
    maps = made_up_maps()
    assert apply_reading(maps, read_prompt("zorblax")) is maps


@pytest.fixture(scope="module")
def pipe():
    torch.manual_seed(0)
    return MatFusePipeline.from_pretrained("tiny", device="cpu")


def tiny(**kw):
    return MaterialRequest(**{"resolution": 64, "steps": 4, **kw})


def test_a_tiny_model_makes_gold_a_metal_and_plaster_a_dielectric(pipe):
    gold, plaster, gold_off = pipe([tiny(prompt="polished gold"), tiny(prompt="white plaster"),
                                    tiny(prompt="polished gold", priors="off")], progress=False)
    spec = srgb_to_linear(gold.specular).reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(spec, database()["Gold"].f0, atol=0.1)
    assert gold.diffuse.max() == 0.0 and gold.roughness.max() <= 0.15
    p = srgb_to_linear(plaster.specular)
    np.testing.assert_allclose(p, 0.04, rtol=1e-3)
    assert gold_off.diffuse.max() > 0.0  # off: the model's maps as they are


def test_an_authored_palette_wins_over_the_implied_one(pipe, monkeypatch):
    seen, strengths = [], []
    real = pipe.model.context
    monkeypatch.setattr(pipe.model, "context", lambda image, text, palette, strength=None: seen.append(palette.clone())
                        or strengths.append(strength) or real(image, text, palette, strength))
    authored = ((0.1, 0.5, 0.9),)
    pipe([tiny(prompt="red brick", palette=authored), tiny(prompt="red brick"), tiny(prompt="red brick", priors="off")],
         progress=False)
    cond = seen[0]  # the batch's conditions (the second call is the unconditional one)
    np.testing.assert_allclose(cond[0].numpy(), np.repeat(np.array(authored, np.float32), 5, axis=0))
    np.testing.assert_allclose(cond[1, 0].numpy(), implied_palette(read_prompt("red brick"))[0], atol=1e-6)
    assert not cond[2].any()  # off: no palette, as before
    assert strengths[0].tolist()[:2] == pytest.approx([1.0, IMPLIED_PALETTE_STRENGTH])  # the words' palette: a hint


def test_priors_are_part_of_the_request_and_its_hash():
    assert tiny(prompt="gold").content_hash() != tiny(prompt="gold", priors="off").content_hash()
    with pytest.raises(RequestError, match="matfuse:priors"):
        tiny(priors="maybe")
    assert tiny(prompt="gold", photo=None).reading is not None
    assert tiny(prompt="gold", priors="off").reading is None


SCENE = """#usda 1.0
(
    defaultPrim = "W"
)

def Xform "W"
{
    def Mesh "Gold" (prepend apiSchemas = ["MatFuseRequestAPI"])
    {
        string matfuse:prompt = "polished gold zorblax"
        int matfuse:resolution = 64
    }
    def Mesh "Off"
    {
        string matfuse:prompt = "polished gold"
        token matfuse:priors = "off"
        int matfuse:resolution = 64
    }
    def Mesh "Palette"
    {
        string matfuse:prompt = "red brick"
        string[] matfuse:palette:hex = ["#3060c0"]
        int matfuse:resolution = 64
    }
    def Mesh "Bad"
    {
        string matfuse:prompt = "gold"
        token matfuse:priors = "sometimes"
    }
}
"""


def cli(*args):
    return subprocess.run([sys.executable, "-m", "matfuse_usd.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO)


def test_requests_says_what_each_prompt_was_read_as_and_generate_records_it(tmp_path, tiny_model):
    from pxr import Usd, UsdShade

    scene = tmp_path / "scene.usda"
    scene.write_text(SCENE)
    out = cli("requests", scene)
    assert out.returncode == 1  # the bad value
    lines = out.stdout.splitlines()
    gold = lines.index(next(l for l in lines if l.startswith("/W/Gold ")))
    assert lines[gold + 1] == ("    prompt read as: metal (Gold), F0 (1.00, 0.77, 0.31), roughness 0.03-0.15, "
                               "palette 3 colours from Gold albedo (not known: zorblax)")
    off = next(l for l in lines if l.startswith("/W/Off "))
    assert off.endswith(" priors=off") and not lines[lines.index(off) + 1].startswith("    ")
    palette = lines.index(next(l for l in lines if l.startswith("/W/Palette ")))
    assert lines[palette + 1].endswith("(the authored palette wins)")
    (error,) = [l for l in out.stderr.splitlines() if l.startswith("ERR")]
    assert "/W/Bad" in error and "matfuse:priors" in error and "'sometimes'" in error

    scene.write_text(SCENE.replace('token matfuse:priors = "sometimes"', ""))
    made = cli("generate", scene, "--out", tmp_path / "out", "--model", tiny_model, "--steps", "2", "--no-thumbnail",
               "--quiet")
    assert made.returncode == 0, made.stderr[-2000:]
    stage = Usd.Stage.Open(str(tmp_path / "out" / "scene.usda"))

    def provenance(prim):
        material, _ = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(prim)).ComputeBoundMaterial()
        return material.GetPrim().GetCustomDataByKey("matfuse")
    assert provenance("/W/Gold")["promptReading"].startswith("metal (Gold), F0 (1.00, 0.77, 0.31)")
    assert provenance("/W/Gold")["priors"] == "on"
    assert provenance("/W/Off")["priors"] == "off" and "promptReading" not in provenance("/W/Off")



def test_the_priors_flag_wins_over_the_attribute():
    from matfuse_usd.parser import build_parser, job_options
    args = build_parser().parse_args(["generate", "scene.usda", "--out", "out", "--priors", "off"])
    options = job_options(args)
    assert options.priors == "off" and options.apply(tiny(prompt="gold")).priors == "off"
    assert job_options(build_parser().parse_args(["generate", "s.usda", "--out", "o"])).apply(
        tiny(prompt="gold", priors="off")).priors == "off"  # no flag: the prim's value
