"""The small SDO/NMT layer: the only place that opens a python-can bus."""

from tkcli.link.config import BusConfig
from tkcli.link.link import Capture, Frame, Link

__all__ = ["BusConfig", "Capture", "Frame", "Link"]
