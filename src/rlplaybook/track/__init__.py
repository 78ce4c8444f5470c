"""Tracking: one Logger facade over pluggable backends, progress display."""

from rlplaybook.track.logger import ConsoleBackend, JsonlBackend, Logger, TensorBoardBackend

__all__ = ["Logger", "ConsoleBackend", "JsonlBackend", "TensorBoardBackend"]
