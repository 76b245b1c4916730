"""iclpipe: trajectory stores, ingest, feature selection and constraint learning.

The names below are the stable public API; every other module and name is internal and may
change between releases. Each name is imported on first use (PEP 562), so `import iclpipe`
stays fast and loads none of polars, pyarrow, torch or gymnasium until a name that needs them
is touched.

| task | names |
|---|---|
| open, write and check a trajectory store | `Store`, `read_info`, `write_store`, `StoreBatch`, `Feature`, `EpisodeColumn`, `StoreInfo`, `validate_store`, `validate_report`, `Validation`, `Failure` |
| ingest | `ingest_highd` + `HighDIngestParams`, `ingest_exid` + `ExiDIngestParams`, `ingest_mcap` + `McapIngestParams`, `ingest_rollouts` + `RolloutsParams` |
| rank features | `select_features` + `FeatureSelectionParams` |
| learn a constraint | `learn` + `LearnParams` |
| evaluate a run | `recovery_of_run`, `verdict_text` |
| use a learned constraint | `load_constraint` (a run directory -> costs of named features; its torch module is a `ConstraintNet`), `iclpipe.wrappers.LearnedCost` (a Gymnasium wrapper writing `info["cost"]`) |
| load a run's policy | `load_policy` |
| errors | `IclpipeError` |

After `iclpipe run` (the quickstart), for instance:

```python
from pathlib import Path

import iclpipe

expert = ".iclpipe/quickstart/expert"            # a store the quickstart wrote
store = iclpipe.Store(expert)                     # checked on opening
print(store.info.episodes, store.feature_names())
metrics = iclpipe.learn(
    iclpipe.LearnParams(expert=expert, env="iclpipe/GridworldA-v0", seed=2),
    Path("runs/icl-seed2"),
)
print(iclpipe.verdict_text(metrics))
constraint = iclpipe.load_constraint("runs/icl-seed2")
print(constraint.features, constraint({"row": [3, 0], "col": [1, 0]}))  # costs in [0, 1]
```
"""

import importlib as _importlib
import typing as _typing

__version__ = "0.1.0"

# Public name -> "module:attribute" it is read from on first access. `__init__.pyi` beside this
# file imports the same names for type checkers and the API docs; they are kept out of this
# file so that importing the package stays light and the pipeline's stage code versions
# (iclpipe.dag.stages, which follows the imports of the .py files) do not take in every module.
_EXPORTS: dict[str, str] = {
    # Stores
    "Store": "iclpipe.store.reader:Store",
    "read_info": "iclpipe.store.reader:read_info",
    "write_store": "iclpipe.store.writer:write_store",
    "StoreBatch": "iclpipe.store.writer:StoreBatch",
    "Feature": "iclpipe.store.schema:Feature",
    "EpisodeColumn": "iclpipe.store.schema:EpisodeColumn",
    "StoreInfo": "iclpipe.store.schema:StoreInfo",
    "validate_store": "iclpipe.store.validate:validate_store",
    "validate_report": "iclpipe.store.validate:validate_report",
    "Validation": "iclpipe.store.validate:Validation",
    "Failure": "iclpipe.store.integrity:Failure",
    # Ingest
    "ingest_highd": "iclpipe.ingest.highd:ingest_highd",
    "HighDIngestParams": "iclpipe.ingest.highd:HighDIngestParams",
    "ingest_exid": "iclpipe.ingest.exid:ingest_exid",
    "ExiDIngestParams": "iclpipe.ingest.exid:ExiDIngestParams",
    "ingest_mcap": "iclpipe.ingest.mcap_ingest:ingest_mcap",
    "McapIngestParams": "iclpipe.ingest.mcap_ingest:McapIngestParams",
    "ingest_rollouts": "iclpipe.demos.rollouts:ingest_rollouts",
    "RolloutsParams": "iclpipe.demos.rollouts:RolloutsParams",
    # Feature selection
    "select_features": "iclpipe.features.selection:select_features",
    "FeatureSelectionParams": "iclpipe.features.selection:FeatureSelectionParams",
    # Constraint learning
    "learn": "iclpipe.constraints.learn_stage:learn",
    "LearnParams": "iclpipe.constraints.learn_stage:LearnParams",
    # Evaluating and loading runs
    "recovery_of_run": "iclpipe.constraints.learn_stage:recovery_of_run",
    "verdict_text": "iclpipe.metrics.recovery:verdict_text",
    "load_constraint": "iclpipe.constraints.use:load_constraint",
    "ConstraintNet": "iclpipe.constraints.network:ConstraintNet",
    "load_policy": "iclpipe.rl.policies:load_policy",
    # Errors
    "IclpipeError": "iclpipe.errors:IclpipeError",
}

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


def __getattr__(name: str) -> _typing.Any:
    """Import a public name on first access and keep it in the module (PEP 562)."""
    target = _EXPORTS.get(name)
    if target is None:
        raise AttributeError(f"module 'iclpipe' has no attribute {name!r}")
    module_name, _, attr = target.partition(":")
    value = getattr(_importlib.import_module(module_name), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
