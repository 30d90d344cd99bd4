"""Report figures and tables drawn from the model (matplotlib, Agg)."""
