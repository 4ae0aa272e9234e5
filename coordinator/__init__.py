"""The composition root: scenario loading, process launch and supervision, the `platoon` CLI."""
