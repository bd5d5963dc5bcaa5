"""deltabench.benchmarks."""
