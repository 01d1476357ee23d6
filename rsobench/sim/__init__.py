"""Simulation: orbit geometry, orientations, the Blender scene, PSFs, blur and degradation.

The lowest layer of the pipeline: it imports nothing from the other subpackages.
"""
