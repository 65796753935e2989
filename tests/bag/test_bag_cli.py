"""`dsip bag info` and `dsip bag recover` output; errors become CliError (exit code 2)."""

from __future__ import annotations

from pathlib import Path

import pytest

from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.writer import BagWriter, WriterConfig
from dsip_ros.cli import main
from tests.bag.util import T0_NS, string_cdr, write_string_bag


def test_info_lists_topics_counts_duration_and_custom_data(tmp_path: Path, capsys) -> None:
    write_string_bag(tmp_path / "b", 11, 0.5, custom={"scenario": "s1", "seed": "4"})
    assert main(["bag", "info", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "Files:             b_0.mcap" in out
    assert "Duration:          5.000000000s" in out
    assert "Messages:          11" in out
    assert "Topic: /chat | Type: std_msgs/msg/String | Count: 11 | Serialization Format: cdr" in out
    assert "Custom data:       scenario=s1" in out and "seed=4" in out


def test_recover_reports_what_it_kept(tmp_path: Path, capsys) -> None:
    w = BagWriter(tmp_path / "k", WriterConfig(chunk_size_bytes=1024)).open()
    w.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
    for i in range(100):
        w.write("/chat", string_cdr(f"m{i}" * 20), T0_NS + i)
    w.flush()  # then "killed": never closed
    assert main(["bag", "recover", str(tmp_path / "k")]) == 0
    out = capsys.readouterr().out
    assert "k_0.mcap: recovered 100 messages" in out and "valid bag, 100 messages" in out
    assert main(["bag", "recover", str(tmp_path / "k")]) == 0
    assert "complete, kept as is" in capsys.readouterr().out


def test_errors_exit_2_with_the_reason(tmp_path: Path, capsys) -> None:
    assert main(["bag", "info", str(tmp_path / "none")]) == 2
    assert "no bag at" in capsys.readouterr().err
    assert main(["bag", "metrics", str(tmp_path / "none")]) == 2
    with pytest.raises(SystemExit):
        main(["replay"])
