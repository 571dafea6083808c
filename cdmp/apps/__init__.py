"""Applications on top of the cell: the CLI, launch, demo, experiments, benchmarks,
telemetry, plots, certificates and the router."""
