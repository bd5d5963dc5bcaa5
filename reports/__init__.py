"""deltabench.reports."""
