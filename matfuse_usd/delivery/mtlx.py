"""A generated material as a MaterialX OpenPBR Surface network: described once as nodes, written
into USD (the `mtlx` render context, by `usd.writer`) and into a `.mtlx` document (here).

    st -> image readers -> open_pbr_surface (base colour, metalness, roughness, normal) -> material

OpenPBR is metalness-based, so the network reads the `basecolor` and `metallic` textures (the
per-texel conversion of MatFuse's specular maps) with the same `normal` and `roughness` files the
UsdPreviewSurface reads. Its default specular IOR 1.5 gives dielectrics F0 0.04, as the
conversion assumes. Colour textures are declared `srgb_texture`, data textures carry none.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

from ..textures import replacing

SURFACE_NODEDEF = "ND_open_pbr_surface_surfaceshader"
MARKER = "written by matfuse-usd"  # a comment in every document this package writes: what it may replace


@dataclass
class Node:
    name: str
    category: str  # the node's MaterialX element name ("image", "open_pbr_surface")
    nodedef: str
    type: str  # of its output "out"
    values: dict[str, tuple[str, object]] = field(default_factory=dict)  # input: (MaterialX type, value)
    links: dict[str, tuple[str, str]] = field(default_factory=dict)  # input: (MaterialX type, upstream node)
    colorspace: str | None = None  # of its `file` input


def network(files: dict[str, str], tileable: bool, normal_convention: str = "opengl") -> list[Node]:
    """The shader nodes of one material, upstream first; the last is the surface shader.
    `files`: texture name -> path as the document or layer should refer to it."""
    address = "periodic" if tileable else "clamp"

    def image(name, kind, colorspace=None):
        return Node(f"{name}_image", "image", f"ND_image_{kind}", kind,
                    {"file": ("filename", files[name]), "uaddressmode": ("string", address),
                     "vaddressmode": ("string", address)}, {"texcoord": ("vector2", "texcoords")}, colorspace)

    nodes = [Node("texcoords", "geompropvalue", "ND_geompropvalue_vector2", "vector2", {"geomprop": ("string", "st")}),
             image("basecolor", "color3", "srgb_texture"), image("metallic", "float"),
             image("roughness", "float"), image("normal", "vector3")]
    normal = "normal_image"
    if normal_convention == "directx":  # green down: n.y' = 1 - n.y before the tangent-space decode
        nodes += [Node("normal_flip", "multiply", "ND_multiply_vector3", "vector3", {"in2": ("vector3", (1.0, -1.0, 1.0))},
                       {"in1": ("vector3", normal)}),
                  Node("normal_opengl", "add", "ND_add_vector3", "vector3", {"in2": ("vector3", (0.0, 1.0, 0.0))},
                       {"in1": ("vector3", "normal_flip")})]
        normal = "normal_opengl"
    nodes += [Node("normalmap", "normalmap", "ND_normalmap_float", "vector3", links={"in": ("vector3", normal)}),
              Node("surface", "open_pbr_surface", SURFACE_NODEDEF, "surfaceshader",
                   links={"base_color": ("color3", "basecolor_image"), "base_metalness": ("float", "metallic_image"),
                          "specular_roughness": ("float", "roughness_image"),
                          "geometry_normal": ("vector3", "normalmap")})]
    return nodes


def _format(value) -> str:
    return ", ".join(str(v) for v in value) if isinstance(value, tuple) else str(value)


def document(materials: dict[str, list[Node]]):
    """A MaterialX document: per material its nodes and a `surfacematerial`, all named after the
    material (a valid MaterialX name: letters, digits, underscores)."""
    import MaterialX as mx  # loads only where a delivery asks for MaterialX
    doc = mx.createDocument()
    doc.addChildOfCategory("comment").setDocString(f" {MARKER} ")
    for material, nodes in materials.items():
        for node in nodes:
            element = doc.addNode(node.category, f"{material}_{node.name}", node.type)
            element.setNodeDefString(node.nodedef)
            for name, (kind, value) in node.values.items():
                element.setInputValue(name, _format(value), kind)
                if name == "file" and node.colorspace:
                    element.getInput("file").setColorSpace(node.colorspace)
            for name, (kind, upstream) in node.links.items():
                element.addInput(name, kind).setNodeName(f"{material}_{upstream}")
        shader = doc.addMaterialNode(f"{material}_material")
        shader.addInput("surfaceshader", "surfaceshader").setNodeName(f"{material}_{nodes[-1].name}")
    return doc


def validate(doc) -> None:
    """Raises ValueError with MaterialX's own message when the document is not valid against the
    standard libraries (OpenPBR included)."""
    import MaterialX as mx  # loads only where a delivery asks for MaterialX
    library = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), library)
    checked = mx.createDocument()
    checked.importLibrary(library)
    checked.copyContentFrom(doc)
    valid, message = checked.validate()
    if not valid:
        raise ValueError(f"MaterialX document is not valid: {' '.join(message.split())}")


def is_our_document(path: str | os.PathLike) -> bool:
    """Whether a file is a regular file holding a document this package wrote (its marker comment)."""
    path = Path(path)
    if path.is_symlink() or not path.is_file():
        return False
    with open(path, "rb") as f:
        return f"<!-- {MARKER} -->".encode() in f.read(4096)


def well_formed(xml: str) -> str:
    """MaterialX's XML with `<` and `>` escaped inside attribute values (it escapes `&` and `"` only,
    so a texture folder named `a<b` made a file no XML parser reads); checked by parsing it."""
    text = re.sub(r'="([^"]*)"', lambda m: '="' + m.group(1).replace("<", "&lt;").replace(">", "&gt;") + '"', xml)
    ElementTree.fromstring(text.encode("utf-8"))
    return text


def write_document(doc, path: str | os.PathLike) -> Path:
    """Validated, then written atomically."""
    import MaterialX as mx  # loads only where a delivery asks for MaterialX
    validate(doc)
    path = Path(path)
    with replacing(path) as tmp:
        tmp.write_text(well_formed(mx.writeToXmlString(doc)), encoding="utf-8")
    return path
