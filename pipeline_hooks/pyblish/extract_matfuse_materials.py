"""Generates the materials into a layer of their own in the staging folder.

context.data: "stagingDir" (default: a 'publish' folder beside the scene), "matfuseOptions" (a dict of
matfuse_usd.hooks.ProcessOptions fields, e.g. {"model": "/models/matfuse", "steps": 50,
"delivery": {"workflow": "metallic", "normal_convention": "directx", "mtlx": True}}).
"""

from pathlib import Path

import pyblish.api


class ExtractMatFuseMaterials(pyblish.api.ContextPlugin):
    order = pyblish.api.ExtractorOrder
    label = "MatFuse materials layer"

    def process(self, context):
        from pxr import Sdf

        from matfuse_usd.hooks import ProcessOptions, process

        stage = context.data["matfuseStage"]
        staging = Path(context.data.get("stagingDir") or Path(context.data["currentFile"]).parent / "publish")
        staging.mkdir(parents=True, exist_ok=True)
        path = staging / f"{Path(context.data['currentFile']).stem}.materials.usda"
        layer = Sdf.Layer.CreateNew(str(path)) if not path.exists() else Sdf.Layer.FindOrOpen(str(path))
        options = ProcessOptions(**{**context.data.get("matfuseOptions", {}), "thumbnail": False})
        result = process(stage, layer, options)
        if result.errors:
            raise RuntimeError("MatFuse generation failed:\n" + "\n".join(map(str, result.errors)))
        layer.Save()
        context.data["matfuseLayer"] = str(path)
        context.data["matfuseResult"] = result
        self.log.info("wrote %d materials into %s", len(result.materials), path)
