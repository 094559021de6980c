"""Agents: scripted nominal controllers (:mod:`agents.nominal`) and the policy contract shared by
scripted controllers and trained models (:mod:`agents.policy`)."""

from agents.nominal import Proportional, StraightLine, ViaPoints
from agents.policy import Policy, RandomPolicy, SB3Policy, ScriptedPolicy

__all__ = [
           "Policy",
           "Proportional",
           "RandomPolicy",
           "SB3Policy",
           "ScriptedPolicy",
           "StraightLine",
           "ViaPoints",
]
