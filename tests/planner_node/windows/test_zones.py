import numpy as np
import pytest

from planner_node.intake.confirmation import MapIndex
from planner_node.windows.zones import ZoneSettings, ZoneTable
from tests.planner_node.planner_doubles import apart_map, crossing_map


@pytest.fixture
def index():
    return MapIndex(crossing_map())


def test_zone_table_finds_the_crossing_on_both_movements(index):
    table = ZoneTable(index, ZoneSettings())
    lanes = [m.lanes for m in table.movements]
    assert lanes == [("s_0", ":c_1_0", "n_0"), ("w_0", ":c_0_0", "e_0")]
    sn, we = 0, 1
    # west->east crosses the northbound lane at x = 1.6 (6.6 m into the box): a 5 x 1.8 m body
    # comes within 1.65 m of the northbound bodies from front x = 1.6 - 0.9 - 1.65 = -0.95 on
    # (u = 4.05; the zone is widened by one 1 m sample) until its rear is 1.65 m past x = 2.5
    assert table.zone_in[we, sn] == pytest.approx(4.05, abs=1.05)
    assert table.zone_out[we, sn] == pytest.approx(4.05 + 5 + 5.1 + 1, abs=1.1)
    assert table.zone_in[sn, we] < table.zone_in[we, sn]       # the crossing is nearer its entry
    assert np.isinf(table.zone_in[sn, sn]) and np.isinf(table.zone_in[we, we])
    # the stop line is before the first zone, and standing there is in nobody's way
    assert table.stop_u_m[we] == pytest.approx(table.zone_in[we, sn] - 0.5)
    assert table.clear_u_m[we] >= table.zone_out[we, sn]


def test_movement_for_lane_chains(index):
    table = ZoneTable(index, ZoneSettings())
    assert table.movement_for(("w_0", ":c_0_0", "e_0")) == 1
    assert table.movement_for((":c_0_0", "e_0")) == 1       # already inside the junction
    assert table.movement_for(("e_0",)) is None              # past it
    assert table.movement_for(("w_0", "e_0")) is None        # no junction-internal lane


def test_a_movement_that_crosses_nothing_has_no_stop_line():
    # two opposite straights 10 m apart: neither has a conflict zone, so neither has a stop line
    free = ZoneTable(MapIndex(apart_map()), ZoneSettings())
    assert len(free.movements) == 2 and np.isinf(free.stop_u_m).all()


def test_settings_validate():
    with pytest.raises(ValueError, match="spacing_m"):
        ZoneSettings(spacing_m=0.0)
    with pytest.raises(ValueError, match="hold_margin_m"):
        ZoneSettings(hold_margin_m=-1.0)
