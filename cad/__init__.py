"""deltabench.cad."""
