"""planner_node.intake.handover against SUMO itself: a vehicle handed to Krauss behind a leader (libsumo)."""

import subprocess

import pytest

from planner_node.intake.handover import (
    RELEASE_MAX_BRAKE_MPS2,
    SUMO_MIN_GAP_M,
    SUMO_TAU_S,
    ExitGap,
    handover_brake_mps2,
)

libsumo = pytest.importorskip("libsumo")
scenario = pytest.importorskip("sim_bridge.scenario")

STEP_S = 0.1
SPEED_MPS = 13.0


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    d = tmp_path_factory.mktemp("straight")
    (d / "n.nod.xml").write_text('<nodes><node id="a" x="0" y="0"/><node id="b" x="1000" y="0"/></nodes>')
    (d / "n.edg.xml").write_text('<edges><edge id="ab" from="a" to="b" numLanes="1" speed="13.89"/></edges>')
    (d / "r.rou.xml").write_text(
        f'<routes><vType id="car" sigma="0"/><route id="r" edges="ab"/>'
        f'<vehicle id="lead" type="car" route="r" depart="0" departPos="300" departSpeed="{SPEED_MPS}"/>'
        f'<vehicle id="fol" type="car" route="r" depart="0" departPos="200" departSpeed="{SPEED_MPS}"/>'
        '</routes>')
    subprocess.run([str(scenario.netconvert_binary()), "-n", str(d / "n.nod.xml"), "-e", str(d / "n.edg.xml"),
                    "-o", str(d / "n.net.xml")], check=True, capture_output=True)
    return d


def _sumo_first_step_decel(d, leader_speed_mps: float, gap_m: float) -> float:
    """Release "fol" at 13 m/s ``gap_m`` behind "lead" at ``leader_speed_mps``, with the car-following
    the bridge gives released vehicles; its deceleration in the first step (m/s^2)."""
    libsumo.start(["sumo", "-n", str(d / "n.net.xml"), "-r", str(d / "r.rou.xml"), "--step-length",
                   str(STEP_S), "--no-step-log", "--no-warnings"])
    try:
        libsumo.simulationStep()
        libsumo.vehicle.setTau("fol", SUMO_TAU_S)
        libsumo.vehicle.setMinGap("fol", SUMO_MIN_GAP_M)
        libsumo.vehicle.setSpeed("lead", leader_speed_mps)
        for _ in range(30):
            libsumo.simulationStep()
        lead_pos = libsumo.vehicle.getLanePosition("lead")
        libsumo.vehicle.moveTo("fol", "ab_0", lead_pos - libsumo.vehicle.getLength("lead") - gap_m)
        libsumo.vehicle.setPreviousSpeed("fol", SPEED_MPS)
        libsumo.simulationStep()
        return (SPEED_MPS - libsumo.vehicle.getSpeed("fol")) / STEP_S
    finally:
        libsumo.close()


@pytest.mark.parametrize(("leader_mps", "gap_m"), [
    (13.0, 1.6), (13.0, 2.0), (13.0, 2.5), (13.0, 4.0),      # the same speed: SUMO brakes 4.2, 2.8, 1.0, 0
    (12.0, 2.0), (10.0, 4.0), (10.0, 8.0), (6.0, 15.0), (6.0, 20.0),   # closing in
])
def test_the_handover_brake_is_never_below_what_sumo_brakes(straight, leader_mps, gap_m):
    sumo = _sumo_first_step_decel(straight, leader_mps, gap_m)
    predicted = handover_brake_mps2(ExitGap(50.0, gap_m, leader_mps), SPEED_MPS, STEP_S)
    assert predicted >= sumo - 0.1, (leader_mps, gap_m, sumo, predicted)
    if sumo >= 9.0 - 1e-6:          # SUMO's emergency deceleration: such a release must be held
        assert predicted > RELEASE_MAX_BRAKE_MPS2
