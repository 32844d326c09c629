"""The words a prompt is read with: measured materials, colour names, finishes and modifiers.

Measured values come from data shipped beside this file (data/README.md): the Physically Based
database (albedo, metalness, IOR; a metal's base colour is its F0) and the xkcd colour survey's
names for sRGB colours. What is written here is only which words name which entry.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

DATA = Path(__file__).with_name("data")
DEFAULT_IOR = 1.5  # the usual dielectric (F0 0.04) where a word names no measured material


@dataclass(frozen=True)
class Material:
    """What a material noun says: a measured entry of the database, or only its kind."""
    name: str  # the database's name ("Stainless Steel"), or the noun for an unmeasured one ("wood")
    metal: bool
    albedo: tuple[float, float, float] | None = None  # linear sRGB: a metal's F0, a dielectric's albedo
    ior: float = DEFAULT_IOR
    measured: bool = True
    form: bool = False  # a word for a shape more than a substance (tiles, plates): any other noun wins

    @property
    def f0(self) -> tuple[float, float, float]:
        """Reflectance at normal incidence, linear: a metal's measured colour, a dielectric's ((n-1)/(n+1))^2."""
        if self.metal:
            return tuple(min(c, 1.0) for c in self.albedo)
        grey = ((self.ior - 1) / (self.ior + 1)) ** 2
        return (grey, grey, grey)


# Words (and phrases) for database entries, beyond the entries' own names.
SYNONYMS = {
    "Aluminum": ("aluminium", "aluminum", "alu"),
    "Brass": ("brass",),
    "Chromium": ("chrome", "chromed", "chromium", "chrome plated"),
    "Copper": ("copper",),
    "Gold": ("gold", "gold leaf", "gold foil"),
    "Iron": ("iron", "cast iron", "wrought iron", "pig iron"),
    "Lead": ("lead sheet",),  # "lead" alone is a verb as often as a metal
    "Nickel": ("nickel",),
    "Platinum": ("platinum",),
    "Silver": ("silver", "sterling silver"),
    "Stainless Steel": ("steel", "stainless", "stainless steel", "sheet steel", "carbon steel"),
    "Titanium": ("titanium",),
    "Tungsten": ("tungsten",),
    "Zinc": ("zinc", "galvanized", "galvanised", "galvanized steel", "galvanised steel"),
    "Asphalt (Fresh)": ("asphalt", "tarmac", "bitumen", "blacktop"),
    "Blackboard": ("blackboard", "chalkboard"),
    "Bone": ("bone",),
    "Brick": ("brick", "bricks", "brickwork", "brick wall"),
    "Car Paint": ("car paint",),
    "Cardboard": ("cardboard",),
    "Charcoal": ("charcoal",),
    "Chocolate": ("chocolate",),
    "Concrete": ("concrete", "cement", "concrete wall"),
    "Glass (Soda-lime)": ("glass", "window glass"),
    "Grass": ("grass", "lawn", "turf"),
    "Ice": ("ice",),
    "Marble": ("marble",),
    "Office Paper": ("paper",),
    "Pearl": ("pearl", "nacre", "mother of pearl"),
    "Plastic (PVC)": ("plastic", "pvc"),
    "Plastic (Acrylic)": ("acrylic", "plexiglass", "perspex"),
    "Polystyrene (Foam)": ("polystyrene", "styrofoam"),
    "Porcelain": ("porcelain",),
    "Quartz": ("quartz",),
    "Salt": ("salt",),
    "Sand": ("sand", "beach sand", "desert sand", "dune", "dunes"),
    "Snow": ("snow", "fresh snow"),
    "Terracotta": ("terracotta", "terra cotta", "terracotta tiles"),
    "Tire": ("tire", "tyre", "rubber", "tire rubber", "tyre rubber"),
    "Whiteboard": ("whiteboard",),
}

# Dielectric substances the database does not measure: their kind (and so a grey F0 of 0.04) is known.
DIELECTRICS = (
    "wood", "wooden", "timber", "oak", "pine", "walnut", "birch", "maple", "teak", "mahogany", "cedar", "ash wood",
    "plywood", "bamboo", "cork", "bark", "floorboards", "parquet", "planks", "plank",
    "stone", "rock", "granite", "sandstone", "limestone", "slate", "basalt", "travertine", "cobblestone",
    "cobblestones", "cobbles", "pebbles", "gravel", "soil", "dirt", "mud", "earth", "ground", "clay", "moss",
    "fabric", "cloth", "velvet", "linen", "cotton", "wool", "denim", "canvas", "silk", "burlap", "carpet", "rug",
    "felt", "leather", "suede", "plaster", "stucco", "mortar", "ceramic", "pottery", "terrazzo", "wallpaper",
    "lacquer", "enamel", "lava", "onyx", "jade", "coral", "ivory", "chalk",
)
FORMS = ("tile", "tiles", "roof tiles", "shingles")  # dielectric shapes: a substance named beside them wins
METALS = ("metal", "metallic", "sheet metal", "metal sheet", "foil")  # a metal, which one unnamed
UNNAMED_METAL = "Stainless Steel"  # what "metal" alone reads as: the most common grey metal

# Finish words: a roughness range (linear) or a change to it; "partial": the metal is bare only in
# places (rust, paint, tarnish are dielectrics over it), where the generated maps show bare metal.
FINISHES = {
    "mirror": (0.0, 0.05), "polished": (0.03, 0.15), "glossy": (0.05, 0.25), "gloss": (0.05, 0.25),
    "shiny": (0.08, 0.3), "lacquered": (0.05, 0.25), "varnished": (0.08, 0.3), "glazed": (0.05, 0.25),
    "wet": (0.03, 0.2), "satin": (0.25, 0.45), "brushed": (0.25, 0.45), "semi gloss": (0.2, 0.4),
    "matte": (0.6, 0.9), "matt": (0.6, 0.9), "rough": (0.7, 0.95), "sandblasted": (0.45, 0.65),
}
ROUGHER = {"weathered": 0.1, "worn": 0.1, "aged": 0.08, "old": 0.05, "dusty": 0.12}  # added to the range
PARTIAL_METAL = ("rusty", "rusted", "rust", "corroded", "tarnished", "oxidized", "oxidised", "painted",
                 "chipped", "patina", "patinated", "enamelled", "enameled")

# Colour modifiers: (lightness added, chroma factor) in CIE Lab.
MODIFIERS = {"dark": (-18, 1.0), "deep": (-10, 1.2), "light": (18, 0.85), "pale": (15, 0.5), "bright": (5, 1.25),
             "dirty": (-8, 0.6), "muted": (0, 0.6), "dusty": (2, 0.6), "faded": (8, 0.6), "vivid": (0, 1.3)}

STOPWORDS = frozenset(
    "a an the of with and or on in at to for from by as its it is are some very slightly texture textures "
    "material materials surface pattern seamless tileable pbr wall walls floor floors roof plate plates sheet "
    "sheets panel panels street road path facade block blocks color colour colored coloured toned tone like "
    "made covered style new clean fine large small big thin thick".split())


@lru_cache(maxsize=1)
def database() -> dict[str, Material]:
    """The Physically Based database's entries by name (data/physically_based.json)."""
    entries = json.loads((DATA / "physically_based.json").read_text())["materials"]
    out = {}
    for e in entries:
        metal = e["metalness"] >= 0.5
        colour = tuple(e["color"])
        # A clear substance's base colour is its transmission, and a plastic's or liquid's its dye or contents.
        see_through = e["category"] in ("Plastic", "Liquid") or min(colour) >= 0.95
        out[e["name"]] = Material(e["name"], metal, None if see_through and not metal else colour,
                                  e.get("ior") or DEFAULT_IOR)
    return out


@lru_cache(maxsize=1)
def nouns() -> dict[str, Material]:
    """Every material word or phrase -> what it names."""
    db = database()
    table = {word: Material(word, False, measured=False) for word in DIELECTRICS}
    table.update({word: Material("tiles", False, measured=False, form=True) for word in FORMS})
    table.update({word: Material(db[UNNAMED_METAL].name, True, db[UNNAMED_METAL].albedo, measured=False)
                  for word in METALS})
    for name, words in SYNONYMS.items():
        table.update({word: db[name] for word in words})
    return table


@lru_cache(maxsize=1)
def colour_names() -> dict[str, tuple[float, float, float]]:
    """xkcd survey name -> sRGB-encoded colour in [0, 1] ("grey", never "gray": prompts are normalised)."""
    names = json.loads((DATA / "xkcd_colours.json").read_text())["colours"]
    out = {}
    for name, hex_value in names.items():
        if name in MODIFIERS or "/" in name or "'" in name:
            continue
        value = tuple(int(hex_value[i:i + 2], 16) / 255 for i in (1, 3, 5))
        out.setdefault(name.replace("gray", "grey"), value)
    return out
