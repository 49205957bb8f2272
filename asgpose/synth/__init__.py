"""Synthetic head renderer (CPU, numba) and MakeHuman head sampling.

Import the submodules directly (``asgpose.synth.render`` etc.); this package imports nothing
so that numba is only loaded by code that renders.
"""
