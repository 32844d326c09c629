"""Renders the scene with its new materials and registers the thumbnail in the materials layer
(`matfuse_usd.hooks.thumbnail_into_layer`: the same picture and registration as `process`)."""

import pyblish.api


class IntegrateMatFuseThumbnail(pyblish.api.ContextPlugin):
    order = pyblish.api.IntegratorOrder
    label = "MatFuse thumbnail"
    families = ["matfuseRequest"]
    hosts = ["*"]

    def process(self, context):
        # Imported when the plug-in runs: Pyblish imports every plug-in to discover it.
        from pxr import Sdf

        from matfuse_usd.hooks import thumbnail_into_layer

        layer = Sdf.Layer.FindOrOpen(context.data["matfuseLayer"])
        image, skipped = thumbnail_into_layer(context.data["matfuseStage"], layer, 256)
        if skipped:
            self.log.warning(skipped)
            return
        layer.Save()
        context.data["matfuseThumbnail"] = str(image)
