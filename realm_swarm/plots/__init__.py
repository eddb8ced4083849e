"""PNG plots of a run directory, rendered headless (matplotlib, Agg) from metrics.jsonl."""
