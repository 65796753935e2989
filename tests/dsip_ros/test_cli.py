from __future__ import annotations

import pytest

from dsip_ros import cli


def test_cli_lists_doctor_and_version(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert "dsip-ros" in capsys.readouterr().out
    assert cli.main(["doctor"]) == 0
    assert "ok      dsip_msgs" in capsys.readouterr().out


def test_unknown_verb_is_an_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-verb"])
    assert exc.value.code == 2
