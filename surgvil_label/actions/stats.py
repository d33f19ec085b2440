"""Per-component statistics of states or actions, as the paper normalises them.

Each component is clipped at its 2nd and 98th percentiles before mean and std are taken,
so a few bad fits cannot stretch the normalisation. min, max, q01 and q99 are of the raw
values (GR00T's loader needs all six keys), and `count` lets a trainer merge these
statistics with its in-house data (pooled mean and variance).
"""

from __future__ import annotations

import numpy as np

CLIP_PERCENTILES = (2.0, 98.0)


def statistics(values: np.ndarray) -> dict[str, list[float]]:
    """Statistics of (N, D) values per component: each key maps to D floats (count to [N]).

    Keys: mean, std (of the values clipped to [clip_low, clip_high]), min, max, q01, q99,
    clip_low, clip_high (the 2nd and 98th percentiles), count.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or len(values) == 0:
        raise ValueError(f"statistics need (N, D) values with N >= 1, got shape {values.shape}")
    low, high = np.percentile(values, CLIP_PERCENTILES, axis=0)
    clipped = np.clip(values, low, high)
    q01, q99 = np.percentile(values, (1.0, 99.0), axis=0)
    stats = {
        "mean": clipped.mean(axis=0), "std": clipped.std(axis=0),
        "min": values.min(axis=0), "max": values.max(axis=0), "q01": q01, "q99": q99,
        "clip_low": low, "clip_high": high,
    }
    return {**{k: v.tolist() for k, v in stats.items()}, "count": [len(values)]}
