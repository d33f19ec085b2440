"""An instrument's geoms as tensors, ordered by kind so each kind is one batched query."""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from surgvil_label.instruments import Instrument
from surgvil_label.render._primitives import PRIMITIVES

KIND_ORDER = tuple(PRIMITIVES)
# MuJoCo maps material shininess in [0, 1] to a Phong exponent of up to 128.
_MAX_EXPONENT = 128.0


@dataclass(frozen=True)
class GeomTable:
    """Geoms sorted by kind. `order` maps sorted position -> index in `instrument.geoms`.

    groups: (kind, slice of sorted positions) per kind present.
    size: (G, 3) MuJoCo sizes, metres; kind: (G,) index into KIND_ORDER.
    rgb: (G, 3) in [0, 1]; specular: (G,); exponent: (G,) Phong exponent.
    """

    order: Tensor
    groups: tuple[tuple[str, slice], ...]
    size: Tensor
    kind: Tensor
    rgb: Tensor
    specular: Tensor
    exponent: Tensor


_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def geom_table(instrument: Instrument, device: torch.device, dtype: torch.dtype) -> GeomTable:
    """The instrument's GeomTable on `device` in `dtype`, built once and cached."""
    per_instrument = _CACHE.setdefault(instrument, {})
    key = (str(device), dtype)
    if key not in per_instrument:
        per_instrument[key] = _build(instrument, device, dtype)
    return per_instrument[key]


def _build(instrument: Instrument, device: torch.device, dtype: torch.dtype) -> GeomTable:
    geoms = instrument.geoms
    order = sorted(range(len(geoms)), key=lambda g: KIND_ORDER.index(geoms[g].kind))
    kinds = [geoms[g].kind for g in order]
    groups = []
    for kind in KIND_ORDER:
        if kind in kinds:
            start = kinds.index(kind)
            groups.append((kind, slice(start, start + kinds.count(kind))))

    def tensor(values) -> Tensor:
        return torch.as_tensor(np.asarray(values, dtype=float), device=device, dtype=dtype)

    return GeomTable(
        order=torch.as_tensor(order, device=device),
        groups=tuple(groups),
        size=tensor([geoms[g].size for g in order]),
        kind=torch.as_tensor([KIND_ORDER.index(k) for k in kinds], device=device),
        rgb=tensor([geoms[g].rgba[:3] for g in order]),
        specular=tensor([geoms[g].specular for g in order]),
        exponent=tensor([max(_MAX_EXPONENT * geoms[g].shininess, 1.0) for g in order]),
    )
