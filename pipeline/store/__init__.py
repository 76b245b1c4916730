"""Trajectory store v1: schema, atomic streaming writer, lazy reader and validation."""

from iclpipe.store.reader import Store, read_info
from iclpipe.store.schema import EpisodeColumn, Feature, StoreInfo
from iclpipe.store.validate import RULES, Failure, validate_store
from iclpipe.store.writer import StoreBatch, write_store

__all__ = [
    "RULES",
    "EpisodeColumn",
    "Failure",
    "Feature",
    "Store",
    "StoreBatch",
    "StoreInfo",
    "read_info",
    "validate_store",
    "write_store",
]
