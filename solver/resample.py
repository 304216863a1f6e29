"""A further view's features moved onto the first view's frames when their clocks differ (issue 23).

A view filmed at another frame rate, or out of step by a fraction of a frame, sees the performance
at other instants than the first view: its frame j shows scene time ``rate * j + offset`` (rate:
the first view's frame rate over this view's; offset: whole and fractional frames). The solve works
on the first view's (the scene's) frames, so each scene frame k takes this view's features at the
instant it shows, interpolated linearly in the image between the view's two frames around it,
matched by bone, kind and their order on the frame (a line drawn on one of the two frames only is
left out there); a frame the view shows exactly takes its features as they are.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .features import FeatureSet

__all__ = ["on_scene_frames", "EXACT"]

# A view time this close to one of its frames is that frame (no interpolation).
EXACT = 1e-6


def on_scene_frames(features: FeatureSet, rate: float = 1.0, offset: float = 0.0) -> FeatureSet:
    """``features`` (one view's, on its own frame numbers) on the scene frames its frames span.

    rate > 0: scene frames per frame of this view; offset: scene frames added (may be fractional).
    An interpolated feature takes the weight of the lower of its two and the ``index`` (the add-on's
    feature number, which its residual is written back to) of the nearer one.
    """
    if not rate > 0.0 or not np.isfinite(rate) or not np.isfinite(offset):
        raise ValueError(f"a view's frame rate ratio must be a positive number and its offset finite, got {rate!r} and {offset!r}")
    if rate == 1.0 and float(offset).is_integer():
        return dataclasses.replace(features, frame=features.frame + int(offset)) if offset else features
    if not len(features):
        return features
    keys = _keys(features)
    by_frame = {}
    for m, k in enumerate(features.frame.tolist()):
        by_frame.setdefault(k, {})[keys[m]] = m
    times = rate * features.frame + offset
    first, last = int(np.ceil(times.min() - EXACT)), int(np.floor(times.max() + EXACT))
    rows, image, weight, index, frames = [], [], [], [], []
    for k in range(first, last + 1):
        t = (k - offset) / rate  # this view's frame time at scene frame k
        a = int(np.floor(t + EXACT))
        w = t - a
        if abs(w) <= EXACT or abs(1.0 - w) <= EXACT:
            exact = a if abs(w) <= EXACT else a + 1
            for m in by_frame.get(exact, {}).values():
                rows.append(m)
                image.append(features.image[m])
                weight.append(features.weight[m])
                index.append(features.index[m])
                frames.append(k)
            continue
        below, above = by_frame.get(a, {}), by_frame.get(a + 1, {})
        for key, m in below.items():
            n = above.get(key)
            if n is None:
                continue
            rows.append(m)
            image.append((1.0 - w) * features.image[m] + w * features.image[n])
            weight.append(min(features.weight[m], features.weight[n]))
            index.append(features.index[m] if w < 0.5 else features.index[n])
            frames.append(k)
    picked = features.select(np.array(rows, dtype=np.intp))
    if not rows:
        return picked
    return dataclasses.replace(picked, frame=np.array(frames, dtype=features.frame.dtype), image=np.array(image),
                               weight=np.array(weight, dtype=float), index=np.array(index, dtype=features.index.dtype))


def _keys(features: FeatureSet) -> list:
    """Per feature (bone, is_line, endpoints_are_joints, its model points, its place among the
    features on its frame with the same four): what the same feature on another frame shares."""
    seen = {}
    keys = []
    for m in range(len(features)):
        base = (int(features.frame[m]), int(features.bone[m]), bool(features.is_line[m]), bool(features.endpoints_are_joints[m]),
                features.model[m].round(9).tobytes())
        count = seen.get(base, 0)
        seen[base] = count + 1
        keys.append(base[1:] + (count,))
    return keys
