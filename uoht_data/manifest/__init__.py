"""Manifests: the schema, the build (spec -> Parquet) and the loader."""
