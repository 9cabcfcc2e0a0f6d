"""Imitation: demonstrations, behaviour cloning, DAgger, apprenticeship learning."""
