"""Types of the public API of `iclpipe` (the names `__init__.py` imports lazily)."""

from iclpipe.constraints.learn_stage import LearnParams as LearnParams
from iclpipe.constraints.learn_stage import learn as learn
from iclpipe.constraints.learn_stage import recovery_of_run as recovery_of_run
from iclpipe.constraints.network import ConstraintNet as ConstraintNet
from iclpipe.constraints.use import load_constraint as load_constraint
from iclpipe.demos.rollouts import RolloutsParams as RolloutsParams
from iclpipe.demos.rollouts import ingest_rollouts as ingest_rollouts
from iclpipe.errors import IclpipeError as IclpipeError
from iclpipe.features.selection import FeatureSelectionParams as FeatureSelectionParams
from iclpipe.features.selection import select_features as select_features
from iclpipe.ingest.exid import ExiDIngestParams as ExiDIngestParams
from iclpipe.ingest.exid import ingest_exid as ingest_exid
from iclpipe.ingest.highd import HighDIngestParams as HighDIngestParams
from iclpipe.ingest.highd import ingest_highd as ingest_highd
from iclpipe.ingest.mcap_ingest import McapIngestParams as McapIngestParams
from iclpipe.ingest.mcap_ingest import ingest_mcap as ingest_mcap
from iclpipe.metrics.recovery import verdict_text as verdict_text
from iclpipe.rl.policies import load_policy as load_policy
from iclpipe.store.integrity import Failure as Failure
from iclpipe.store.reader import Store as Store
from iclpipe.store.reader import read_info as read_info
from iclpipe.store.schema import EpisodeColumn as EpisodeColumn
from iclpipe.store.schema import Feature as Feature
from iclpipe.store.schema import StoreInfo as StoreInfo
from iclpipe.store.validate import Validation as Validation
from iclpipe.store.validate import validate_report as validate_report
from iclpipe.store.validate import validate_store as validate_store
from iclpipe.store.writer import StoreBatch as StoreBatch
from iclpipe.store.writer import write_store as write_store

__version__: str

__all__ = [
    "ConstraintNet",
    "EpisodeColumn",
    "ExiDIngestParams",
    "Failure",
    "Feature",
    "FeatureSelectionParams",
    "HighDIngestParams",
    "IclpipeError",
    "LearnParams",
    "McapIngestParams",
    "RolloutsParams",
    "Store",
    "StoreBatch",
    "StoreInfo",
    "Validation",
    "__version__",
    "ingest_exid",
    "ingest_highd",
    "ingest_mcap",
    "ingest_rollouts",
    "learn",
    "load_constraint",
    "load_policy",
    "read_info",
    "recovery_of_run",
    "select_features",
    "validate_report",
    "validate_store",
    "verdict_text",
    "write_store",
]
