"""The natural-outlier labels: each kind on scripted reports, and right on a tracked sequence."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.sim.follow import Follower
from vmj.sim.labels import LABELS, count_labels, label_markers, label_rates
from vmj.sim.trackers import TrackerOptions

from .test_trackers import Scripted

OK, LOST, JUMPED, DRIFTED, PHANTOM = (LABELS[k].code for k in LABELS)


def test_each_kind_on_scripted_reports() -> None:
    # two markers at (0, 0) and (50, 0); a distractor at (100, 0)
    truth = np.array([[10.0, 10.0, 60.0, 10.0]] * 6)
    vis = np.array([[True, True]] * 5 + [[False, True]])
    targets = np.array([[[10.0, 10.0], [60.0, 10.0], [110.0, 10.0]]] * 6)
    s = np.array(
        [
            [11.0, 10.0, 60.0, 14.9],  # both within 5 px
            [0.0, 0.0, 60.0, 10.0],  # marker 0 not reported
            [59.0, 10.0, 60.0, 10.0],  # marker 0 on its neighbour
            [18.0, 10.0, 109.0, 10.0],  # marker 0 8 px off; marker 1 on the distractor
            [10.0, 16.0, 60.0, 10.0],  # marker 0 6 px off
            [10.0, 10.0, 60.0, 10.0],  # marker 0 reported while hidden
        ]
    )
    found = np.array([[True, True], [False, True]] + [[True, True]] * 4)
    codes = label_markers(s, found, truth, vis, 5.0, targets)
    assert codes.tolist() == [
        [OK, OK],
        [LOST, OK],
        [JUMPED, OK],
        [DRIFTED, JUMPED],
        [DRIFTED, OK],
        [PHANTOM, OK],
    ]
    assert codes.dtype == np.int8
    assert count_labels(codes) == {"ok": 6, "lost": 1, "jumped": 2, "drifted": 2, "phantom": 1}
    rates = label_rates(codes)
    assert rates["jumped"] == 2 / 12 and rates["rows"] == 5 / 6
    # without distractors a report on no marker's place is drift, not a jump
    alone = label_markers(s, found, truth, vis, 5.0)
    assert alone[3].tolist() == [DRIFTED, DRIFTED]


def test_hidden_and_unreported_is_ok() -> None:
    codes = label_markers(
        np.zeros((1, 2)), np.zeros((1, 1), bool), np.zeros((1, 2)), np.zeros((1, 1), bool), 5.0
    )
    assert codes.tolist() == [[OK]]


def test_labels_are_right_on_a_tracked_sequence() -> None:
    """Every marker-frame labelled an outlier is more than the threshold from the truth
    (or unreported while visible, or reported while hidden); every other one within it."""
    # a smooth sweep from rest (up to 25 px a frame: out of the window, back, onto the
    # twin), as a camera moves: the template's gate bounds the change of its motion
    k = np.arange(60)
    xs, ys = 160 - 90 * np.cos(0.28 * k), 100 - 50 * np.cos(0.3 * k)
    marker = [
        (int(np.clip(np.rint(x), 30, 290)), int(np.rint(y))) for x, y in zip(xs, ys, strict=True)
    ]
    twin = [(u + 38, v) if u + 38 < 300 else (u - 38, v) for u, v in marker]
    world = Scripted(marker, [twin])
    threshold = 1.0
    out = Follower(
        TrackerOptions(tracker="template", track_window=61, track_score=0.3, track_patch=13),
        world,
        ids=(0,),
        label_px=threshold,
    ).follow(np.zeros((len(marker), 1)))
    d = np.hypot(*(out.s - out.s_true).T)
    codes = out.labels[:, 0]
    found, vis = out.found[:, 0], out.visible_true[:, 0]
    far = (codes == JUMPED) | (codes == DRIFTED)
    assert (d[far] > threshold).all() and found[far].all()
    assert (d[codes == OK] <= threshold).all()
    assert (~found[codes == LOST]).all() and vis[codes == LOST].all()
    # the sequence exercises more than one kind (else the test proves little)
    assert (codes == OK).sum() >= 10 and (codes == JUMPED).sum() >= 10 and (codes == DRIFTED).any()


def test_bad_threshold_and_shapes_are_refused() -> None:
    z = np.zeros((2, 4))
    f = np.zeros((2, 2), bool)
    with pytest.raises(ParameterError, match="label_px"):
        label_markers(z, f, z, f, 0.0)
    with pytest.raises(VmjError, match="shape"):
        label_markers(z, f, np.zeros((2, 6)), f, 5.0)
    with pytest.raises(VmjError, match="targets"):
        label_markers(z, f, z, f, 5.0, np.zeros((2, 1, 2)))


def test_the_data_format_table_lists_every_label() -> None:
    import re
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "data-format.md").read_text()
    rows = re.findall(r"^\| `([a-z]+)` \| (\d+) \|", text, flags=re.M)
    assert [(name, int(code)) for name, code in rows] == [(k.name, k.code) for k in LABELS.values()]
