"""Replay buffers as pure functions over state dataclasses."""

from mjx_picker.replay import sum_tree, uniform

__all__ = ["sum_tree", "uniform"]
