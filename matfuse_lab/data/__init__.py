"""Training data: procedural materials and dataset folders (official MatFuse layout, MatSynth)."""
