"""The lab: training, the procedural data and evaluation. The runtime (generate, batch, the hooks)
imports none of it (import-linter checks); `matfuse-usd train` and `eval` load it on demand."""
