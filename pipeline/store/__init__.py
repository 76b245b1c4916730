"""Trajectory store v1: schema, atomic streaming writer, checked reader and validation."""

from iclpipe.store.integrity import Failure
from iclpipe.store.reader import Store, read_info
from iclpipe.store.schema import EpisodeColumn, Feature, FileRecord, StoreInfo
from iclpipe.store.validate import RULES, Validation, validate_report, validate_store
from iclpipe.store.writer import StoreBatch, write_store

__all__ = [
    "RULES",
    "EpisodeColumn",
    "Failure",
    "Feature",
    "FileRecord",
    "Store",
    "StoreBatch",
    "StoreInfo",
    "Validation",
    "read_info",
    "validate_report",
    "validate_store",
    "write_store",
]
