"""Offline RL datasets: flat transitions, relabelling by a reward model, Minari export."""

from recouple_core.offline.transitions import TransitionData, load_transitions

__all__ = ["TransitionData", "load_transitions"]
