"""asgpose: facial pose estimation with Anisotropic Spherical Gaussian label distributions.

Importing the package loads nothing heavy: the torch modules are imported on use.
"""

__version__ = "0.1.0"
