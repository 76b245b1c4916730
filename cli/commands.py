"""Imports every command module so each registers its commands on the app."""

from iclpipe.cli import (  # noqa: F401
    constraint_cmds,
    envs_cmds,
    features,
    ingest_driving,
    ingest_sim,
    learn,
    mcap_cmds,
    minari_cmds,
    run_cmds,
    store_cmds,
)
