"""Collects the scene's MatFuse request prims: one instance per request prim (invalid ones too), of
family "matfuseRequest", named by its prim path. Deselect an instance and its material is not made."""

import pyblish.api


class CollectMatFuseRequests(pyblish.api.ContextPlugin):
    order = pyblish.api.CollectorOrder
    label = "MatFuse requests"
    hosts = ["*"]  # any host whose Python has USD (pxr): Maya, Houdini, usdview, a farm's or a shell's

    def process(self, context):
        # Imported when the plug-in runs: Pyblish imports every plug-in to discover it.
        from matfuse_usd.usd.reader import request_prims
        from matfuse_usd.usd.scene import open_scene

        scene = context.data.get("currentFile")
        if not scene:
            raise RuntimeError("context.data['currentFile'] must name the USD scene to publish")
        stage = open_scene(scene)
        context.data["matfuseStage"] = stage
        for prim in request_prims(stage):  # the prims `matfuse-usd requests` lists, instance proxies too
            path = str(prim.GetPath())
            instance = context.create_instance(path, family="matfuseRequest", families=["matfuseRequest"])
            instance.data.update(primPath=path, label=path, publish=True)
