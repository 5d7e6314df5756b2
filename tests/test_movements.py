"""The movement vocabulary: label format, the paper's lists, and no simulator behind it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from handtune.movements import (
    MOVEMENTS_13,
    MOVEMENTS_16,
    PAPER_ORDER,
    movement_label,
    movement_target,
)
from handtune.session import DOF_NAMES


def test_movement_lists_follow_the_paper():
    labels = [label for label, _ in MOVEMENTS_13]
    assert len(labels) == 13 and len(set(labels)) == 13
    for name in DOF_NAMES:
        assert f"{name}+" in labels and f"{name}-" in labels
    assert labels[-1] == "thumb_flex- index_flex-"
    np.testing.assert_array_equal(MOVEMENTS_13[-1][1], [-1, 0, -1, 0, 0, 0])
    extra = [label for label, _ in MOVEMENTS_16[13:]]
    assert extra == [
        "thumb_flex+ index_flex+ middle_flex+",
        "thumb_flex- index_flex- middle_flex-",
        "thumb_flex+ index_flex+",
    ]
    for label, target in MOVEMENTS_16:
        np.testing.assert_array_equal(movement_target(label), target)


def test_the_12_directions_come_in_the_papers_order():
    assert sorted(PAPER_ORDER) == sorted(DOF_NAMES)
    expected = [f"{name}{sign}" for name in PAPER_ORDER for sign in "+-"]
    assert [label for label, _ in MOVEMENTS_13[:12]] == expected
    for _, target in MOVEMENTS_16:
        assert not target.flags.writeable  # shared constants are read-only


def test_label_format_round_trips_and_rejects_bad_labels():
    target = np.array([0.0, 0.0, 1.0, -1.0, 0.0, 0.0])
    label = movement_label(target)
    assert label == f"{DOF_NAMES[2]}+ {DOF_NAMES[3]}-"  # DOF order, whatever the paper's
    np.testing.assert_array_equal(movement_target(label), target)
    assert movement_label(np.zeros(6)) == "rest"
    for bad in ("thumb_twist+", "thumb_flex", "thumb_flex+ thumb_flex-", "", "rest"):
        with pytest.raises(ValueError, match="movement"):
            movement_target(bad)


def test_the_simulator_re_exports_the_vocabulary():
    from handtune import simulate

    assert simulate.MOVEMENTS_13 is MOVEMENTS_13 and simulate.MOVEMENTS_16 is MOVEMENTS_16
    assert simulate.movement_label is movement_label
    assert simulate.movement_target is movement_target


def test_importing_movements_does_not_import_the_simulator():
    code = (
        "import sys, handtune.movements; "
        "print(sorted(m for m in sys.modules if m.startswith('handtune.simulate')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"
