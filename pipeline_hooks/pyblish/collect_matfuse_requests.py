"""Collects the scene's MatFuse request prims: one instance per request (invalid ones too)."""

import pyblish.api


class CollectMatFuseRequests(pyblish.api.ContextPlugin):
    order = pyblish.api.CollectorOrder
    label = "MatFuse requests"

    def process(self, context):
        from matfuse_usd.usd.reader import request_prims
        from matfuse_usd.usd.scene import open_scene

        scene = context.data.get("currentFile")
        if not scene:
            raise RuntimeError("context.data['currentFile'] must name the USD scene to publish")
        stage = open_scene(scene)
        context.data["matfuseStage"] = stage
        for prim in request_prims(stage):  # the prims `matfuse-usd requests` lists, instance proxies too
            instance = context.create_instance(str(prim.GetPath()), family="matfuseRequest")
            instance.data["primPath"] = str(prim.GetPath())
