"""rsobench: dataset generator and benchmark for images and poses of resident space objects.

Python API (imported lazily, so ``import rsobench`` stays cheap)::

    rsobench.load_spec(path)      # a validated DatasetSpec from a TOML file
    rsobench.generate(spec, out)  # render a dataset (resumes finished work)
    rsobench.load_index(path)     # the dataset's index as a pandas DataFrame
    rsobench.load_manifest(path)  # its manifest as a dict
    rsobench.dataset.verify(path)         # a list of problems, empty when whole
"""

__version__ = "0.1.0"

_API = {
    "load_spec": "dataset.spec",
    "generate": "dataset.generate",
    "load_index": "dataset.layout",
    "load_manifest": "dataset.layout",
    "verify": "dataset.verify",
}
__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f".{_API[name]}", __name__), name)
    raise AttributeError(f"module 'rsobench' has no attribute {name!r}")
