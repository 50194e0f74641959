"""Pair synthesis: template/search training pairs from detection images (UOHT) and from videos (OSTrack).

config.py: `PairConfig` (defaults cited from OSTrack and the paper); crop.py: the jittered crop as one affine warp,
with its box and padding-mask transforms; augment.py: both recipes' augmentation draws and the albumentations
photometric steps; dataset.py: `PairDataset`; target.py: the centre heat-map target; preview.py: a contact
sheet of pairs.
"""
