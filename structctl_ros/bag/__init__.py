"""Rosbag2-compatible MCAP bags: write, read, recover, export.

Nothing in this package imports rclpy: the recorder and player nodes
(:mod:`structctl_ros.nodes.recorder`, :mod:`structctl_ros.nodes.player`) hand
already-serialized CDR bytes to :class:`~structctl_ros.bag.writer.BagWriter` and
take them back from :class:`~structctl_ros.bag.reader.BagReader`.
"""
from __future__ import annotations

from structctl_ros.bag.msgdefs import message_definition, type_description_hash
from structctl_ros.bag.reader import BagInfo, BagMessage, BagReader, TopicSummary, bag_info
from structctl_ros.bag.metadata import QosProfile
from structctl_ros.bag.writer import BagWriter, WriteSummary

__all__ = [
    "BagInfo",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "QosProfile",
    "TopicSummary",
    "WriteSummary",
    "bag_info",
    "message_definition",
    "type_description_hash",
]
