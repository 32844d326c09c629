"""Renders the scene with its new materials and registers the thumbnail in the materials layer."""

from pathlib import Path

import pyblish.api


class IntegrateMatFuseThumbnail(pyblish.api.ContextPlugin):
    order = pyblish.api.IntegratorOrder
    label = "MatFuse thumbnail"

    def process(self, context):
        from pxr import Sdf, Usd

        from matfuse_usd.hooks import register_thumbnail_in_layer
        from matfuse_usd.preview.thumbnail import render_stage
        from matfuse_usd.textures import write_image
        from matfuse_usd.usd.output import thumbnail_name

        layer_path = Path(context.data["matfuseLayer"])
        preview = Sdf.Layer.CreateAnonymous(".usda")
        preview.subLayerPaths = [str(layer_path), str(Path(context.data["currentFile"]).resolve())]
        name = thumbnail_name(layer_path.stem)  # beside the layer, named after it
        image = write_image(layer_path.parent / name, render_stage(Usd.Stage.Open(preview), 256).image)
        layer = Sdf.Layer.FindOrOpen(str(layer_path))
        register_thumbnail_in_layer(layer, context.data["matfuseStage"], f"./{name}")
        layer.Save()
        context.data["matfuseThumbnail"] = str(image)
