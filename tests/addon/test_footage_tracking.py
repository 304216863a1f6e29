"""The line tracker on real footage (the Sports2D walk) against the joint labels, through the
benchmark's harness (tests/bench/footage_tracking.py) on a short range: lines given on labelled
frames 0, 30 and 60 of the shipped clip (the video's 40, 70, 100), scored on 10, 20, 40 and 50.

The targets here are modest, the tracker's present level with some room (docs/decisions/addon.md,
Tracking): issue 21's (95 % carried, 2 / 6 px) are far off and the benchmark prints them.
"""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench"))
import footage_tracking as ft  # noqa: E402


def _run(footage, first, last):
    result, keys = ft.track(footage, first, last)
    table = ft.score(footage, result, first, keys)
    print(f"\n{os.path.basename(footage.path)}, frames {first}-{last}, lines given on {keys}:\n{ft.format_table(table)}")
    return result, keys, table


def _check(footage, first, result, keys, table):
    # The given lines come back unchanged on their frames, as the user drew them.
    drawn, _ = ft.given_lines(footage.labels, first, first + len(result.frames) - 1)
    given = np.isfinite(drawn).all(axis=(2, 3))
    assert given[[k - first for k in keys]].sum() == 18 and np.array_equal(result.endpoints_px[given], drawn[given])
    everything = ft.summary(table["all"])
    # Some of the lines between are placed, near her joints (her shin is about 95 px long).
    assert table["all"]["placed"] >= 0.25 * table["all"]["visible"]
    assert everything["placed_median_px"] <= 12.0
    # A limb the labels mark occluded is not placed with confidence.
    assert table["all"]["occluded"] >= 2 and everything["hidden"] >= 0.9


def test_the_shipped_clip_tracked_between_lines_every_30_frames():
    footage = ft.clip_footage()
    result, keys, table = _run(footage, 0, 60)
    _check(footage, 0, result, keys, table)


def test_the_full_video_tracked_between_lines_every_30_frames():
    footage = ft.shared_footage()
    if footage is None:
        pytest.skip(f"the full Sports2D video is not at {ft.fl.SHARED_VIDEO} (it is in ../shared/data, not in a clone)")
    result, keys, table = _run(footage, 40, 100)
    _check(footage, 40, result, keys, table)


def test_the_doubted_threshold_is_the_add_ons():
    from video_animation_studio.addon import feature_store

    assert ft.DOUBTED == feature_store.LOW_CONFIDENCE


def test_the_peer_is_the_given_lines_straight_between_their_keys():
    footage = ft.clip_footage()
    peer, keys = ft.interpolated(footage, 0, 60)
    drawn, given_keys = ft.given_lines(footage.labels, 0, 60)
    assert keys == given_keys == [0, 30, 60]
    given = np.isfinite(drawn).all(axis=(2, 3))
    assert np.array_equal(peer.endpoints_px[given], drawn[given])
    both = given[30] & given[60]
    assert both.sum() >= 5
    np.testing.assert_allclose(peer.endpoints_px[45, both], 0.5 * (drawn[30, both] + drawn[60, both]))
    np.testing.assert_allclose(peer.endpoints_px[40, both], (2 * drawn[30, both] + drawn[60, both]) / 3)
    assert not np.isfinite(peer.endpoints_px[45, ~both]).any()
    # Keys 30 frames apart are most of a stride apart: straight lines between them miss her
    # limbs by tens of pixels, so what the tracker places has to come from the video.
    s = ft.summary(ft.score(footage, peer, 0, keys)["all"])
    print(f"\npeer on the shipped clip, frames 0-60: median {s['median_px']:.1f} px, p95 {s['p95_px']:.1f} px")
    assert s["median_px"] > 30.0


@pytest.mark.parametrize("which", ["clip", "full"])
def test_the_pose_model_carries_her_limbs_between_lines_every_30_frames(which):
    footage = ft.clip_footage() if which == "clip" else ft.shared_footage()
    if footage is None:
        pytest.skip(f"the full Sports2D video is not at {ft.fl.SHARED_VIDEO} (it is in ../shared/data, not in a clone)")
    first = 0 if which == "clip" else 40
    result, keys = ft.detected(footage, first, first + 60)
    table = ft.score(footage, result, first, keys)
    s = ft.summary(table["all"])
    print(f"\npose model, {os.path.basename(footage.path)} frames {first}-{first + 60}, lines given on {keys}:\n{ft.format_table(table)}")
    # Issue 21's carried and hidden targets; its 2 / 6 px are not reached (docs/decisions/addon.md).
    assert s["carried"] >= 0.95 and s["hidden"] >= 0.9
    assert s["median_px"] <= 14.0 and s["p95_px"] <= 35.0
