"""Methods: the registry and protocols of recovery and pose methods, the built-in
baselines, the deconvolution solvers, and the store of restored images.
"""
