"""Fails the publish with every request problem (missing files, bad values), one line each."""

import pyblish.api


class ValidateMatFuseRequests(pyblish.api.ContextPlugin):
    order = pyblish.api.ValidatorOrder
    label = "MatFuse requests are valid"

    def process(self, context):
        from matfuse_usd.hooks import validate

        problems = validate(context.data["matfuseStage"])
        if problems:
            raise ValueError("invalid MatFuse requests:\n" + "\n".join(problems))
