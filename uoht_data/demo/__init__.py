"""`uoht demo`: every stage of the pipeline on a small synthetic dataset family it writes itself."""
