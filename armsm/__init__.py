"""Hierarchical state machines for vision-guided pick-and-place (track-and-grasp, pick-and-place)."""
