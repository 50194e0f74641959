"""Evaluation on UOT100 / UTB180: benchmark layouts, tracking runs (track.py, with or without MBPP),
one-pass-evaluation scoring, a synthetic look-alike benchmark."""
