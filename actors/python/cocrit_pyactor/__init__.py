"""Python actors for cocrit: any Gymnasium env stepped in Python, speaking the run's protocol
over iceoryx2 shared memory, so that the Rust learner trains on it as on its own envs.

`python -m cocrit_pyactor spaces|actor|evaluator ...` (the launcher starts them; see
`deploy/launch.sh --gym-env`)."""
