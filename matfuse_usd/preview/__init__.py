"""Previews: stage to pyrender scene, scene thumbnails, material contact sheets."""
