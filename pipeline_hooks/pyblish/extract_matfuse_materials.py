"""Generates the selected requests' materials into a layer of their own in the staging folder, all in
one job (they batch on the model); each instance records its material (instance.data["matfuseMaterial"]).

context.data: "stagingDir" (default: a 'publish' folder beside the scene), "matfuseOptions" (a dict of
matfuse_usd.JobOptions fields, e.g. {"model": "/models/matfuse", "steps": 50,
"delivery": {"workflow": "metallic", "normal_convention": "directx", "mtlx": True}}; the textures go
to "texture_dir" when it names one, else to textures/ beside the layer).
"""

from pathlib import Path

import pyblish.api


class ExtractMatFuseMaterials(pyblish.api.ContextPlugin):
    order = pyblish.api.ExtractorOrder
    label = "MatFuse materials layer"
    families = ["matfuseRequest"]  # runs where the publish holds a selected request instance
    hosts = ["*"]

    def process(self, context):
        # Imported when the plug-in runs: Pyblish imports every plug-in to discover it.
        from pxr import Sdf

        from matfuse_usd.hooks import JobOptions, process

        selected = {i.data["primPath"]: i for i in context
                    if i.data.get("family") == "matfuseRequest" and i.data.get("publish", True)}
        stage = context.data["matfuseStage"]
        staging = Path(context.data.get("stagingDir") or Path(context.data["currentFile"]).parent / "publish")
        staging.mkdir(parents=True, exist_ok=True)
        path = staging / f"{Path(context.data['currentFile']).stem}.materials.usda"
        layer = Sdf.Layer.CreateNew(str(path)) if not path.exists() else Sdf.Layer.FindOrOpen(str(path))
        settings = dict(context.data.get("matfuseOptions", {}))
        texture_dir = settings.pop("texture_dir", None)
        options = JobOptions(**settings, thumbnail=False)  # the integrator pictures the published layer
        result = process(stage, layer, options, prims=selected, texture_dir=texture_dir)
        for prim, material in result.materials.items():
            selected[prim].data["matfuseMaterial"] = material
        for error in result.errors:
            if error.prim in selected:
                selected[error.prim].data.setdefault("matfuseProblems", []).append(
                    {"prim": error.prim, "attribute": error.attribute, "message": error.reason})
        if result.errors:
            raise RuntimeError(f"MatFuse generation failed for {', '.join(sorted({e.prim for e in result.errors}))}: "
                               + "; ".join(map(str, result.errors)))
        layer.Save()
        context.data["matfuseLayer"] = str(path)
        context.data["matfuseResult"] = result
        self.log.info("wrote %d materials into %s", len(result.materials), path)
