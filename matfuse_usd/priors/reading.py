"""`read_prompt`: what a prompt says about a material's measured values, read word by word.

    read_prompt("polished gold").summary()
    # 'metal (Gold), F0 (1.00, 0.77, 0.31), roughness 0.03-0.15, palette 3 colours'

Material nouns (with synonyms and compounds: "cast iron", "tire rubber", "terracotta roof tiles"),
colour words with their modifiers ("dark red", "pale blue"), and finish words ("polished",
"brushed", "rusty") are found in that order of length: the longest phrase the tables know wins.
A word that names both a substance and a colour ("gold", "sand", "brick") is the material unless
another substance is named ("gold fabric": fabric, coloured gold). Words the tables do not know
change nothing and are listed in `unknown`. No torch, no USD: the reading is plain data.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..maps import linear_to_srgb
from .lexicon import (FINISHES, MODIFIERS, PARTIAL_METAL, ROUGHER, STOPWORDS, Material, colour_names,
                      nouns)

MAX_PHRASE = 3  # words
SECONDARY = ("with", "and", "on", "over", "under")  # what follows is another material: "bricks with mortar"


@dataclass(frozen=True)
class ColourWord:
    name: str  # as the survey names it: "dark red"
    srgb: tuple[float, float, float]  # sRGB-encoded, before modifiers
    modifiers: tuple[str, ...] = ()  # "dark", "pale", ... (lexicon.MODIFIERS), applied in Lab
    main: bool = True  # of the material itself, not of what comes "with" it ("gold flecks")


@dataclass(frozen=True)
class PromptReading:
    prompt: str
    material: Material | None = None
    colours: tuple[ColourWord, ...] = ()
    material_modifiers: tuple[str, ...] = ()  # modifiers of the noun itself: "dark marble"
    roughness: tuple[float, float] | None = None  # linear range the finish implies
    partial_metal: bool = False  # rusty, painted, tarnished: bare only where the generated maps show metal
    words: tuple[tuple[str, str], ...] = ()  # (phrase, what it was read as), in prompt order
    unknown: tuple[str, ...] = ()

    @property
    def metal(self) -> bool | None:
        return None if self.material is None else self.material.metal

    @property
    def palette_source(self) -> tuple[float, float, float] | None:
        """The colour the implied palette is built around (sRGB-encoded), before any modifier: the
        first colour word's, else the measured noun's (a metal's: its specular-workflow diffuse; none
        for a rusty or painted one, whose rust and paint are the model's to colour)."""
        main = [c for c in self.colours if c.main]
        if main:
            return main[0].srgb
        if self.material is not None and self.material.albedo is not None and not self.partial_metal:
            albedo = self.material.albedo
            if self.material.metal:  # a bare metal's diffuse is near black: 5 % of its F0
                albedo = tuple(METAL_DIFFUSE * min(c, 1.0) for c in albedo)
            return tuple(float(c) for c in linear_to_srgb(np.asarray(albedo)))
        return self.colours[0].srgb if self.colours else None

    @property
    def changes_anything(self) -> bool:
        return self.material is not None or self.roughness is not None or self.palette_source is not None

    def summary(self) -> str:
        """One line: `metal (Gold), F0 (1.00, 0.77, 0.31), roughness 0.03-0.15, palette 3 colours`."""
        parts = []
        m = self.material
        if m is not None:
            where = " where bare" if self.partial_metal else ""
            kind = f"metal{where} ({m.name})" if m.metal else f"dielectric ({m.name})"
            f0 = m.f0
            parts.append(f"{kind}, F0 ({', '.join(f'{c:.2f}' for c in f0)})" if m.metal
                         else f"{kind}, F0 {f0[0]:.3f}")
        if self.roughness is not None:
            parts.append(f"roughness {self.roughness[0]:.2f}-{self.roughness[1]:.2f}")
        if self.palette_source is not None:
            from_albedo = (m is not None and m.albedo is not None and not self.partial_metal
                           and not any(c.main for c in self.colours))
            named = [f"{m.name} albedo"] * from_albedo + [c.name for c in self.colours]
            parts.append(f"palette {len(palette_plan(self))} colours from {', '.join(named)}")
        text = ", ".join(parts) if parts else "nothing known"
        if self.unknown:
            text += f" (not known: {', '.join(self.unknown)})"
        return text


METAL_DIFFUSE = 0.05  # a bare metal's diffuse, as a share of its F0: what the training data's metals have
PALETTE_SPREAD = 8.0  # CIE L* between the implied palette's shades of one colour
PALETTE_SHADES = 3  # shades of the main colour in an implied palette (the others: one each)
# The colours a material's diffuse takes: an implied colour is kept inside them (CIE L*, chroma).
# A colour word's pure hue is no material's (xkcd "red" is #e50000, chroma 97): given as a brick's
# palette, the shipped model turned it green, while a brick red of chroma 52 came out within dE 7-9.
PALETTE_LIGHTNESS = (10.0, 86.0)
PALETTE_CHROMA = 50.0
# How far the implied palette's token goes from the absent palette's (1: an authored palette's). On the
# shipped model (benchmarks/prompts.py, 2 seeds): at 1.0 the palette overrode the prompt's material
# (family 69.9 %, against 74.3 % with priors off); at 0.6 family 77.9 %, colour words 98.3 %, measured
# materials 86.2 %.
IMPLIED_PALETTE_STRENGTH = 0.6


def palette_plan(reading: PromptReading) -> list[tuple[tuple[float, float, float], tuple[str, ...], float]]:
    """The implied palette before colour conversion: (sRGB, modifiers, L* offset) per colour, main first."""
    if reading.palette_source is None:
        return []
    main = [c for c in reading.colours if c.main]
    if main or (reading.colours and (reading.material is None or reading.material.albedo is None)):
        first = (main or reading.colours)[0]
        others, main_modifiers = [c for c in reading.colours if c is not first], first.modifiers
    else:  # the measured albedo, then the colours of what comes with it
        others, main_modifiers = reading.colours, reading.material_modifiers
    offsets = [0.0] + [sign * PALETTE_SPREAD * (k // 2 + 1) for k, sign in
                       zip(range(PALETTE_SHADES - 1), (-1, 1) * PALETTE_SHADES)]
    plan = [(reading.palette_source, main_modifiers, o) for o in offsets]
    plan += [(c.srgb, c.modifiers, 0.0) for c in others]
    return plan[:5]


def implied_palette(reading: PromptReading) -> tuple[tuple[float, float, float], ...]:
    """The palette a prompt implies, sRGB-encoded in [0, 1], most important colour first; () when none."""
    plan = palette_plan(reading)
    if not plan:
        return ()
    from ..imaging_libraries import cv2  # CIE Lab as scikit-image has it (within 0.1 dE), without scipy's 0.5 s import in a generate

    out = []
    for srgb, modifiers, offset in plan:
        lab = cv2.cvtColor(np.float32([[srgb]]), cv2.COLOR_RGB2Lab)[0, 0].astype(np.float64)
        light, chroma = offset, 1.0
        for word in modifiers:
            light, chroma = light + MODIFIERS[word][0], chroma * MODIFIERS[word][1]
        lightness = min(max(lab[0] + light, PALETTE_LIGHTNESS[0]), PALETTE_LIGHTNESS[1])
        chroma *= min(1.0, PALETTE_CHROMA / max(float(np.hypot(lab[1], lab[2])) * chroma, 1e-6))
        lab = np.float32([[[lightness, lab[1] * chroma, lab[2] * chroma]]])
        out.append(tuple(float(min(max(c, 0.0), 1.0)) for c in cv2.cvtColor(lab, cv2.COLOR_Lab2RGB)[0, 0]))
    return tuple(out)


def _tokens(prompt: str) -> list[str]:
    text = prompt.lower().replace("gray", "grey").replace("colour", "color")
    return re.findall(r"[a-z]+", text)


def _singular(phrase: str) -> str:
    for ending, replacement in (("ies", "y"), ("es", ""), ("s", "")):
        if phrase.endswith(ending) and not phrase.endswith("ss"):
            return phrase[: -len(ending)] + replacement
    return phrase


def _lookup(phrase: str) -> dict:
    """Every table that knows the phrase (or its singular): {"noun": Material, "colour": sRGB, ...}."""
    found = {}
    for form in dict.fromkeys((phrase, _singular(phrase), phrase[:-1] if phrase.endswith("es") else phrase)):
        if form in nouns():
            found.setdefault("noun", nouns()[form])
        if form in colour_names():
            found.setdefault("colour", colour_names()[form])
    if phrase in FINISHES:
        found["finish"] = FINISHES[phrase]
    if phrase in ROUGHER:
        found["rougher"] = ROUGHER[phrase]
    if phrase in PARTIAL_METAL:
        found["partial"] = True
    if phrase in MODIFIERS:
        found["modifier"] = True
    return found


@lru_cache(maxsize=4096)
def read_prompt(prompt: str) -> PromptReading:
    """What `prompt` says: its material, colours, finish (lexicon.py), and the words it does not know."""
    tokens = _tokens(prompt)
    spans = []  # (phrase, what the tables know of it)
    i = 0
    while i < len(tokens):
        for length in range(min(MAX_PHRASE, len(tokens) - i), 0, -1):
            phrase = " ".join(tokens[i:i + length])
            found = _lookup(phrase)
            if found:
                spans.append((phrase, found))
                i += length
                break
        else:
            spans.append((tokens[i], {}))
            i += 1

    material_phrase, material, cut = _material(spans)

    colours, words, unknown, pending = [], [], [], []
    finish, rougher, partial, noun_modifiers = None, 0.0, False, ()
    for index, (phrase, found) in enumerate(spans):
        is_material = phrase == material_phrase
        if "modifier" in found and not is_material:
            pending.append(phrase)
            continue
        if "colour" in found and not is_material:
            if "partial" in found and material is not None and material.metal:  # "rust" on a metal
                partial = True
                words.append((phrase, "partly bare metal"))
                pending = []
                continue
            colours.append(ColourWord(phrase, found["colour"], tuple(pending), main=index < cut))
            words.append((" ".join(pending + [phrase]), "colour"))
            pending = []
            continue
        if is_material:
            noun_modifiers = tuple(pending)
            words.append((" ".join(pending + [phrase]), "material"))
            pending = []
            continue
        for word in pending:  # a modifier before no colour: "dusty" can still be a finish
            if word in ROUGHER:
                rougher += ROUGHER[word]
                words.append((word, "finish"))
            else:
                unknown.append(word)
        pending = []
        if "finish" in found:
            finish = finish or found["finish"]  # the first finish named sets the range
            words.append((phrase, "finish"))
        elif "rougher" in found:
            rougher += found["rougher"]
            words.append((phrase, "finish"))
        elif "partial" in found:
            partial = partial or (material is not None and material.metal)
            words.append((phrase, "partly bare metal" if partial else "finish, for metals only"))
        elif "noun" in found:
            words.append((phrase, "form" if found["noun"].form else "another material"))
        elif phrase not in STOPWORDS:
            unknown.append(phrase)
    for word in pending:
        (words.append((word, "finish")) if word in ROUGHER else unknown.append(word))
        rougher += ROUGHER.get(word, 0.0)

    # Only a finish word sets the range: the database's roughness is its render's, not a texture's (its
    # brick's 0.9 against 0.52-0.58 for the real bricks' roughness maps in fixtures/real-pbr).
    roughness = finish
    if roughness is not None and rougher:
        roughness = (min(roughness[0] + rougher, 1.0), min(roughness[1] + rougher, 1.0))
    return PromptReading(prompt, material, tuple(colours), noun_modifiers, roughness, partial, tuple(words),
                         tuple(dict.fromkeys(unknown)))


def _material(spans: list[tuple[str, dict]]) -> tuple[str | None, Material | None, int]:
    """(phrase, material, where its main part ends) the prompt is about: a noun of its main part (before "with", "and", "on"),
    where a substance that is not also a colour wins ("gold fabric"), then one that is ("red bricks");
    a named metal wins over "metal"; a form ("tiles") only when no substance is named."""
    cut = next((i for i, (p, _) in enumerate(spans) if p in SECONDARY and i > 0), len(spans))
    for part in (spans[:cut], spans[cut:]):
        nouns_here = [(p, f) for p, f in part if "noun" in f]
        plain = [(p, f["noun"]) for p, f in nouns_here if not f["noun"].form and "colour" not in f]
        dual = [(p, f["noun"]) for p, f in nouns_here if not f["noun"].form and "colour" in f]
        if plain:
            phrase, material = min(plain, key=lambda pn: _rank(pn[1]))
            named = [(p, n) for p, n in dual if n.metal]
            if material.metal and not material.measured and named:  # "gold metal plates": gold
                return *named[0], cut
            return phrase, material, cut
        if dual:
            return *dual[0], cut
        if nouns_here:
            return nouns_here[0][0], nouns_here[0][1]["noun"], cut
    return None, None, cut


def _rank(material: Material) -> int:
    """Which noun is the material when several are named: measured, then unmeasured substances, then "metal"."""
    if material.measured:
        return 0
    return 2 if material.metal else 1
