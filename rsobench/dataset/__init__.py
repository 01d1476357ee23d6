"""Datasets: specs, generation on dask, the on-disk layout and its readers, verify, preview.

Built on :mod:`rsobench.sim`; :mod:`rsobench.dataset.layout` reads a dataset without
importing bpy, astropy or torch.
"""
