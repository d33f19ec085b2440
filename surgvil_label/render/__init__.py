"""Differentiable rendering of instrument models for render-and-compare fitting.

`render` draws an Instrument's primitive geoms (sphere, capsule, cylinder, box,
ellipsoid) through a pinhole camera in pure torch: a soft silhouette from exact
ray-to-geom signed distances, the depth of the first hit, and a shaded image, all
differentiable w.r.t. the shaft pose, the joints and the intrinsics. `crop_intrinsics`
makes the intrinsics of a window of the frame (e.g. around the wrist) rendered at any
resolution, so detail can be rendered without rendering the whole frame. `render_views`
renders several such windows of the same configurations in one pass.
"""

from surgvil_label.render._camera import crop_intrinsics
from surgvil_label.render._renderer import Rendering, View, render, render_views

__all__ = ["Rendering", "View", "crop_intrinsics", "render", "render_views"]
