"""An output folder written as its materials are made.

    with OutputWriter(stage, out, delivery) as output:
        for material in materials:          # e.g. as the model makes them
            output.add(material)            # its textures to disk now; its maps are not kept
        paths = output.finish()             # the layers, the one switch; then .mtlx / .glb

Each material's textures are written as it is added, into a staging folder of this process
(`textures/.staging.<host>-<pid>.tmp`, which other runs' clean-up leaves alone while the process lives), so
a scene of thousands of requests holds one batch of maps at a time. `finish` takes the folder's
lock, moves the textures into `textures/` under their final names, and writes the materials layer
and then the root layer, the run's one switch (see `output.py`). Leaving the block without
`finish` removes the staging folder; a killed run's is removed by the next run into the folder.
A glTF delivery keeps each material's maps until `finish` (the .glb files embed them).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import replace
from pathlib import Path

from filelock import FileLock
from pxr import Sdf, Usd

from ..delivery import Delivery
from ..delivery.mtlx import is_our_document, write_document
from ..delivery.texture_maps import delivered_textures, resized
from ..errors import OutputError
from ..textures import WRITE_FORMATS, TextureError, sync_dir, temp_path, write_image
from .output import LOCK_NAME, TEXTURE_DIR, check_output_dir, check_space, collect_garbage, source_files, space_error
from .scene import require_stage
from .writer import (GeneratedMaterial, MaterialNames, OutputPaths, PlacedMaterial, export_atomic, root_layer,
                     author_layer, delivery_record, materials_document, needed_bytes, output_paths)


class TextureStaging:
    """Each added material's textures written at once into a staging folder inside `folder`
    (`.staging.<host>-<pid>.tmp`), its maps dropped (kept with `keep_maps`); `place` names the
    materials in order and moves their textures into `folder`. A context manager: leaving it
    removes the staging folder."""

    def __init__(self, folder: Path, delivery: Delivery, keep_maps: bool = False):
        self.folder, self.delivery, self.keep_maps = Path(folder), delivery, keep_maps
        self.staging = temp_path(self.folder / "staging")
        self.added: list[tuple[GeneratedMaterial, dict[str, Path]]] = []  # (material, staged texture files)

    def __enter__(self) -> "TextureStaging":
        return self

    def __exit__(self, *_) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def add(self, material: GeneratedMaterial) -> None:
        ext = WRITE_FORMATS[self.delivery.texture_format][0]
        slot = len(self.added)  # its staged names; the final ones are given in `place`, in order
        self.staging.mkdir(parents=True, exist_ok=True)
        files = {name: write_image(self.staging / f"{slot}_{name}.{ext}", pixels, self.delivery.texture_format,
                                   content_named=True)
                 for name, pixels in delivered_textures(material.maps, self.delivery, material.request.tileable).items()}
        self.added.append((material if self.keep_maps else replace(material, maps=None), files))

    def materials(self, order: list | None = None) -> list[GeneratedMaterial]:
        """The added materials, in `order` (requests) when given."""
        added = self.added
        if order is not None:
            rank = {id(request): i for i, request in enumerate(order)}
            added = sorted(added, key=lambda item: rank[id(item[0].request)])
        return [material for material, _ in added]

    def place(self, stage: Usd.Stage, order: list | None = None) -> list[PlacedMaterial]:
        """Material paths and texture stems given in `order`, and the staged textures moved to them."""
        staged = {id(material.request): files for material, files in self.added}
        names, placed = MaterialNames(stage), []
        self.folder.mkdir(parents=True, exist_ok=True)
        for material in self.materials(order):
            path = names.material_path(material.request)
            stem = names.texture_stem(path)
            files = {}
            for name, file in staged[id(material.request)].items():
                digest_and_ext = file.name.split(".", 1)[1]  # <slot>_<name>.<digest>.<ext>
                files[name] = self.folder / f"{stem}_{name}.{digest_and_ext}"
                os.replace(file, files[name])  # content-named: a file already there has these bytes
            placed.append(PlacedMaterial(material.request, material.provenance, path, stem, files))
        sync_dir(self.folder)
        return placed


class OutputWriter:
    def __init__(self, stage: Usd.Stage, out_dir: str | os.PathLike, delivery: Delivery = Delivery(),
                 needed: int = 0):
        """Raises OutputError (refused, nothing written) when the folder cannot take the output;
        `needed`: the bytes the whole output may take, checked against the free space now."""
        require_stage(stage, "OutputWriter")
        self.stage, self.delivery = stage, delivery
        self.source = Path(stage.GetRootLayer().realPath).resolve()
        self.out = check_output_dir(out_dir, self.source)
        self.needed = needed
        if needed:
            check_space(self.out, needed)
        self.textures = TextureStaging(self.out / TEXTURE_DIR, delivery,
                                       keep_maps=delivery.gltf or delivery.gltf_materials_only)

    def __enter__(self) -> "OutputWriter":
        return self

    def __exit__(self, *_) -> None:
        self.textures.__exit__()

    @property
    def added(self):
        return self.textures.added

    def add(self, material: GeneratedMaterial) -> None:
        """Write the material's textures now; only a glTF delivery keeps its maps."""
        try:
            self.textures.add(material)
        except (OSError, TextureError) as err:
            raise self._write_error(err) from None

    def finish(self, extra_layer_data: dict | None = None, order: list | None = None) -> OutputPaths:
        """The added materials into the output: all or nothing. `order`: the requests in the order
        their materials are authored and named (default: the order they were added)."""
        root_path, materials_name = output_paths(self.source, self.out)
        keep = source_files(self.source)
        with FileLock(str(self.out / LOCK_NAME)):
            collect_garbage(self.out, keep)  # what dead runs left
            try:
                placed = self.textures.place(self.stage, order)
                layer, textures, materials = author_layer(self.stage, placed, f"./{TEXTURE_DIR}", self.delivery)
                materials_path = export_atomic(layer, materials_name, content_named=True)
                root = root_layer([f"./{materials_path.name}", str(self.source)], self.stage,
                                   {"materialsLayer": materials_path.name, "delivery": self.delivery.signature(),
                                    **(extra_layer_data or {})})
                export_atomic(root, root_path)  # the switch: from here on the output is this run's
                extras = _write_extras(root_path, layer, self.delivery, self.textures.materials(order), materials)
            except BaseException as err:  # a SIGTERM or Ctrl-C too
                collect_garbage(self.out, keep)  # this run's files: the previous output is left as it was
                if isinstance(err, (OSError, TextureError)):
                    raise self._write_error(err) from None
                raise
            collect_garbage(self.out, keep)  # the previous run's files
            _remove_undelivered(root_path, self.delivery, keep)
        return OutputPaths(root_path, materials_path, textures, materials, extras)

    def _write_error(self, err: BaseException) -> OutputError:
        return space_error(err, self.out, self.needed) or OutputError(f"{self.out}: {err}")


def write_output(stage: Usd.Stage, out_dir: str | os.PathLike, generated: list[GeneratedMaterial],
                 delivery: Delivery = Delivery(), extra_layer_data: dict | None = None) -> OutputPaths:
    """Write textures, the materials layer and the root layer for `stage`'s root layer: all or nothing;
    then the delivery's MaterialX document and glTF files beside them.

    Raises OutputError when the folder cannot take the output (refused before anything is written)
    or when a write fails (a full disk): the previous output is then left exactly as it was."""
    require_stage(stage, "write_output")
    needed = needed_bytes([g.maps.resolution[0] for g in generated], delivery)
    with OutputWriter(stage, out_dir, delivery, needed) as output:
        for material in generated:
            output.add(material)
        return output.finish(extra_layer_data)


def _remove_undelivered(root_path: Path, delivery: Delivery, keep: set[Path]) -> None:
    """An earlier run's <stem>.mtlx or <stem>.glb that this run's delivery does not include: the
    .mtlx names textures the garbage collection has just removed, the .glb shows the old materials.
    Only files this package wrote (their marker) are removed; a user's own file of that name stays."""
    from ..delivery.gltf import is_our_glb  # pygltflib only where glTF is delivered
    for suffix, wanted, ours in ((".mtlx", delivery.mtlx, is_our_document), (".glb", delivery.gltf, is_our_glb)):
        stale = root_path.with_suffix(suffix)
        if not wanted and stale.resolve() not in keep and ours(stale):
            stale.unlink(missing_ok=True)


def _write_extras(root_path: Path, materials_layer: Sdf.Layer, delivery: Delivery,
                  generated: list[GeneratedMaterial], materials: dict[str, str]) -> list[Path]:
    """OUT/<stem>.mtlx and the glTF files, from the output just written."""
    extras = []
    if delivery.mtlx:
        extras.append(write_document(materials_document(materials_layer), root_path.with_suffix(".mtlx")))
    if not (delivery.gltf or delivery.gltf_materials_only):
        return extras
    size = delivery.texture_size
    made = {materials[g.request.prim_path]: (resized(g.maps, size, g.request.tileable) if size else g.maps,
                                             g.request.tileable) for g in generated}
    if delivery.gltf:
        from ..delivery.gltf import write_scene_glb  # pygltflib only for a glTF delivery
        extras.append(write_scene_glb(Usd.Stage.Open(str(root_path)), made, root_path.with_suffix(".glb")))
    if delivery.gltf_materials_only:
        from ..delivery.gltf import write_material_glb  # pygltflib only for a glTF delivery
        for path, (maps, tileable) in made.items():
            name = delivery_record(materials_layer, path)["name"]
            extras.append(write_material_glb(name, maps, tileable, root_path.parent / "materials" / f"{name}.glb"))
    return extras
