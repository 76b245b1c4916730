"""Gymnasium environments with known (or data-defined) constraints, scalar and batched.

Importing this package registers the `iclpipe/...` ids with Gymnasium; the API lives in
`iclpipe.envs.registry` (get_spec, make, make_batched, list_specs).
"""

from iclpipe.envs import registry as registry
