"""Demonstrations: expert, nominal and random rollouts, driving rollouts and the synthetic
highD/exiD traffic behind `iclpipe synth`; above `rl` and `constraints`, which train the
policies, and below the stages and the CLI."""
