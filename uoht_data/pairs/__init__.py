"""Pair synthesis: template/search training pairs from detection images (UOHT) and from videos (OSTrack).

config.py: `PairConfig` (defaults cited from OSTrack and the paper); convention.py: the crop convention ("exact" |
"ostrack"), chosen once; crop.py: the jittered crop in either convention, with its box and padding-mask
transforms; augment.py: both recipes' augmentation draws and the albumentations photometric steps; dataset.py:
`PairDataset`; target.py: the centre heat-map target; preview.py: a contact sheet of pairs.
"""
