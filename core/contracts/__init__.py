"""The ground floor: what every wing and every plugin may import, and which imports nothing of recon.

Stage base classes (the dataset source's too), the spec nodes of pipeline files, the errors a
user reads, the image normalisation, and the geometry of views, cameras and grids. Internal:
plugins import these names from :mod:`recon.core`, their one public surface.
"""
