"""deltabench.estimation."""
