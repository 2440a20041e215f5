"""Reconstruction of a user's images: the ReconstructionPipeline, its output files and the local web page."""
