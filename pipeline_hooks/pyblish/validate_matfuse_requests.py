"""Fails each request instance whose request has problems (missing files, bad values), naming its prim
and attributes; instance.data["matfuseProblems"] holds them as data ({"prim", "attribute", "message"})."""

import pyblish.api


class ValidateMatFuseRequests(pyblish.api.InstancePlugin):
    order = pyblish.api.ValidatorOrder
    label = "MatFuse request is valid"
    families = ["matfuseRequest"]
    hosts = ["*"]

    def process(self, instance):
        # Imported when the plug-in runs: Pyblish imports every plug-in to discover it.
        from matfuse_usd.hooks import problems

        context = instance.context
        if "matfuseProblems" not in context.data:  # read the stage's requests once for every instance
            context.data["matfuseProblems"] = problems(context.data["matfuseStage"])
        mine = [e for e in context.data["matfuseProblems"] if e.prim == instance.data["primPath"]]
        instance.data["matfuseProblems"] = [{"prim": e.prim, "attribute": e.attribute, "message": e.reason}
                                            for e in mine]
        if mine:
            raise ValueError(f"{instance.data['primPath']}: invalid MatFuse request: "
                             + "; ".join(f"{e.attribute}: {e.reason}" if e.attribute else e.reason for e in mine))
