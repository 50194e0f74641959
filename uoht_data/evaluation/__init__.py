"""Evaluation on UOT100 / UTB180: benchmark layouts, one-pass-evaluation scoring, a synthetic look-alike benchmark."""
