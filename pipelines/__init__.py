"""Pipelines users come for, each a library function that writes its curves and plots into a run folder.

``pipelines`` sits at the top of the dependency chain (``pipelines -> imitation -> planners -> mbpg``):
a pipeline composes experts from ``planners``, cloning from ``imitation`` and learners from ``mbpg``,
so it cannot live in any of the three without reversing an import. ``demos/`` holds one thin script per
pipeline and the ``mbpg`` command line reaches them as subcommands.
"""
