"""The pipeline files bundled with iclpipe (package data), e.g. the quickstart that
`iclpipe run` runs when no file is given."""
