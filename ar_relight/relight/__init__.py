"""The relight stage: per-vertex radiance from precomputed transfer and the lighting, by the
paper's grid method, exactly per vertex, or by the classic peers (SH PRT, Ng 2003), each a
:class:`Relighter` (the contract, ``relight.base``); the result file.

The names below are imported on first use (PEP 562), so that reading the methods'
declarations (``relight.methods``, which the CLI needs to build its flags) does not load
Embree or trimesh.
"""

import importlib

_HOME = {"METHODS": "methods", "make_relighter": "methods", "NgPRT": "ng2003",
         "DEFAULT_CAP_DEG": "paper", "ExactRelighter": "exact", "GridRelighter": "paper",
         "read_result": "result", "write_result": "result", "check_result_path": "result",
         "RESULT_SUFFIXES": "result", "SHPRT": "sh", "method": "methods",
         "live_methods": "methods", "Relighter": "base"}

__all__ = sorted(_HOME)


def __getattr__(name):
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_HOME[name]}"), name)
    globals()[name] = value
    return value
