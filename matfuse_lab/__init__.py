"""The lab: training, the procedural data and evaluation (`python -m matfuse_lab train|eval`), kept
in the checkout beside the plug-in and not installed with it. The plug-in imports none of it
(import-linter checks); the lab imports the plug-in's model, maps and files."""
