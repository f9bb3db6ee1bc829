"""Replay buffers as pure functions over state dataclasses."""

from mjx_picker.replay import prioritized, sum_tree, uniform

__all__ = ["prioritized", "sum_tree", "uniform"]
