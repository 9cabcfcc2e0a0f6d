"""Pipelines users come for, each a library function that writes its curves and plots into a run folder.

``pipelines`` sits at the top of the dependency chain (``pipelines -> imitation -> planners -> mbpg``):
a pipeline composes experts from ``planners``, cloning from ``imitation`` and learners from ``mbpg``,
so it cannot live in any of the three without reversing an import. ``demos/`` holds one thin script per
pipeline and the ``mbpg`` command line reaches them as subcommands.
"""

import importlib
from typing import Any

# name -> module; imported on first use, so `mbpg envs` does not pay for planners and imitation.
_PUBLIC = {
    "run_imitate_refine": "pipelines.imitate_refine",
    "ImitateRefineConfig": "pipelines.imitate_refine",
    "ImitateRefineResult": "pipelines.imitate_refine",
    "run_model_free_vs_model_based": "pipelines.model_based",
    "MFvsMBResult": "pipelines.model_based",
    "run_vanilla_vs_natural": "pipelines.vanilla_natural",
    "VanillaNaturalResult": "pipelines.vanilla_natural",
    "run_alphago": "pipelines.alphago",
    "run_alphago_seeds": "pipelines.alphago",
    "AlphaGoConfig": "pipelines.alphago",
    "AlphaGoResult": "pipelines.alphago",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    if name not in _PUBLIC:
        raise AttributeError(f"module 'pipelines' has no attribute {name!r}")
    return getattr(importlib.import_module(_PUBLIC[name]), name)
