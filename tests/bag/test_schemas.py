"""ros2msg definitions as rosbag2 concatenates them; type hashes from rosidl's .json."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic

from dsip_ros.bag import schemas
from dsip_ros.bag.errors import SchemaNotFoundError

MSG_DIR = Path(__file__).resolve().parents[2] / "msgs" / "dsip_msgs" / "msg"
DSIP_TYPES = sorted(f"dsip_msgs/msg/{p.stem}" for p in MSG_DIR.glob("*.msg"))


def test_dependencies_follow_rosbag2_parsing() -> None:
    text = "\n".join([
        "# comment naming geometry_msgs/Point should not count",
        "uint8 CONST=3",
        "std_msgs/Header header",
        "Trajectory[] trajs",
        "LaneShape[<=4] bounded",
        "builtin_interfaces/Time[3] fixed",
        "string<=8 short_name",
        "float64[] values",
    ])
    assert schemas.msg_dependencies(text, "dsip_msgs") == [
        "builtin_interfaces/Time", "dsip_msgs/LaneShape", "dsip_msgs/Trajectory", "std_msgs/Header",
    ]


def test_plan_definition_is_root_then_each_dependency_once() -> None:
    text = schemas.message_definition("dsip_msgs/msg/Plan")
    root = (MSG_DIR / "Plan.msg").read_text()
    assert text.startswith(root)
    blocks = text.split("\n" + "=" * 80 + "\n")
    names = [b.splitlines()[0] for b in blocks[1:]]
    # depth first, the dependencies of one file sorted (rosbag2's std::set order)
    assert names == [
        "MSG: dsip_msgs/Trajectory", "MSG: builtin_interfaces/Duration", "MSG: builtin_interfaces/Time",
        "MSG: dsip_msgs/TrajectoryPoint", "MSG: std_msgs/Header",
    ]
    assert blocks[1].split("\n", 1)[1] == (MSG_DIR / "Trajectory.msg").read_text()


@pytest.mark.parametrize("type_name", DSIP_TYPES)
def test_every_dsip_definition_parses_with_mcap_ros2(type_name: str) -> None:
    text = schemas.message_definition(type_name)
    generated = generate_dynamic(type_name, text)
    assert type_name in generated


def test_type_hash_matches_rosidl_json() -> None:
    h = schemas.type_hash("std_msgs/msg/String")
    assert h == "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    assert schemas.type_hash("std_msgs/String") == h


def test_unknown_types_raise_clear_errors() -> None:
    with pytest.raises(SchemaNotFoundError, match="not installed"):
        schemas.message_definition("no_such_pkg/msg/Thing")
    with pytest.raises(SchemaNotFoundError, match=r"no Nope\.msg"):
        schemas.message_definition("std_msgs/msg/Nope")
    with pytest.raises(ValueError, match="not of the form"):
        schemas.split_type_name("String")
