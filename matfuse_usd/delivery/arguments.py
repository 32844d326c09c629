"""The delivery's command-line flags, shared by `generate` and `batch`."""

from __future__ import annotations

import argparse

from . import MAX_TEXTURE_SIZE, NORMAL_CONVENTIONS, TEXTURE_FORMATS, WORKFLOWS, Delivery


def add_delivery_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("delivery (how the maps are written; the maps are the same)")
    g.add_argument("--workflow", choices=WORKFLOWS, default="specular",
                   help="UsdPreviewSurface workflow: specular (MatFuse's maps, default) or metallic (base colour, "
                        "metallic and roughness textures, converted per texel)")
    g.add_argument("--normal-convention", choices=NORMAL_CONVENTIONS, default="opengl",
                   help="normal texture files: opengl (green up, USD's; default) or directx (green down); "
                        "USD and MaterialX read either correctly, glTF always gets opengl (its specification's)")
    g.add_argument("--texture-format", choices=TEXTURE_FORMATS, default="png8", help="texture files (default png8)")
    g.add_argument("--texture-size", type=power_of_two(MAX_TEXTURE_SIZE),
                   help="resize the textures to this power of two on writing (default: the maps' size)")
    g.add_argument("--mtlx", action="store_true",
                   help="also a MaterialX OpenPBR network per material (mtlx render context) and OUT/<scene>.mtlx")
    g.add_argument("--gltf", action="store_true", help="also OUT/<scene>.glb: the scene's meshes with the materials")
    g.add_argument("--gltf-materials-only", action="store_true",
                   help="also OUT/materials/<material>.glb: each material on a unit quad")
    g.add_argument("--usdz", action="store_true", help="also OUT/<scene>.usdz: the output packaged in one file")


def delivery_from_arguments(args: argparse.Namespace) -> Delivery:
    return Delivery(workflow=args.workflow, normal_convention=args.normal_convention,
                    texture_format=args.texture_format, texture_size=args.texture_size, mtlx=args.mtlx,
                    gltf=args.gltf, gltf_materials_only=args.gltf_materials_only, usdz=args.usdz)


def power_of_two(largest: int):
    """An argparse type: a power of two from 1 to `largest`."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < 1 or value > largest or value & (value - 1):
            raise argparse.ArgumentTypeError(f"{value} is not a power of two from 1 to {largest}")
        return value
    return parse
