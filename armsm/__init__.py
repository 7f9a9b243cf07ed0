"""Hierarchical state machines for vision-guided pick-and-place.

(track-and-grasp and pick-and-place; see the state-machine issue).
"""
