"""Imitation: demonstrations from any policy, behaviour cloning, DAgger, apprenticeship learning.

Experts are any :class:`mbpg.Policy` (a planner, a trained learner); the policies trained here are
the same torch policies the learners use, so a cloned policy can start any learner.
"""

from mbpg.interfaces import Policy

__all__ = ["Policy"]
