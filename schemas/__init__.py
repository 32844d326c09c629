"""The codeless MatFuseRequestAPI USD schema plug-in (installed as matfuse_usd.schemas)."""
