"""Replay buffers as pure functions over state dataclasses."""

from mjx_picker.replay import uniform

__all__ = ["uniform"]
