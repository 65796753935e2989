import numpy as np

from planner_node.windows.conditioning import boxes_from_disks

PATH = np.column_stack([np.arange(50.0), np.zeros(50)])     # along x, one point per metre


def test_a_disk_near_the_path_becomes_the_stretch_it_covers_over_its_steps():
    # |x - 10| < sqrt(2^2 - 0.5^2) = 1.94: points 9, 10 and 11, so the stretch [9, 12) m
    boxes = boxes_from_disks(PATH, np.array([[10.0, 0.5, 2.0, 5, 8]]), 0.1)
    assert boxes == ((0.5, 0.8, 9.0, 12.0),)


def test_disks_off_the_path_or_not_finite_give_no_box():
    disks = np.array([[10.0, 5.0, 2.0, 1, 2], [np.nan, 0.0, 2.0, 1, 2], [20.0, 0.0, 0.0, 1, 2]])
    assert boxes_from_disks(PATH, disks, 0.1) == ()
    assert boxes_from_disks(PATH, np.zeros((0, 5)), 0.1) == ()


def test_consecutive_disks_of_one_constraint_merge_and_apart_ones_do_not():
    disks = np.array([[10.0, 0.0, 1.5, 3, 3], [11.0, 0.0, 1.5, 4, 4], [40.0, 0.0, 1.5, 3, 3]])
    boxes = boxes_from_disks(PATH, disks, 0.1)
    assert len(boxes) == 2
    (t0, t1, lo, hi), far = sorted(boxes, key=lambda b: b[2])
    assert (t0, t1, lo, hi) == (0.30000000000000004, 0.4, 9.0, 13.0)
    assert far[2:] == (39.0, 42.0)
