"""Plan signatures (dsip_ros.signing): keys, signing, and every rejection the executors make."""

from __future__ import annotations

import stat
import struct
from pathlib import Path

import numpy as np
import pytest

from dsip_ros import types as t
from dsip_ros import wire
from dsip_ros.signing import (
    PRIVATE_KEY_FILE,
    PUBLIC_KEY_FILE,
    SIGNATURE_BYTES,
    KeyFileError,
    PlanBytesError,
    PlanSigner,
    PlanVerifier,
    VerifierConfig,
    generate_key_pair,
    load_private_key,
    signature_slot,
)


def _plan(plan_id: int, time_s: float, n: int = 3) -> t.Plan:
    trajs = tuple(t.Trajectory(
        vehicle_id=f"v{i}", plan_id=plan_id, start_time_s=time_s, time_step_s=0.1,
        points_xy_m=np.column_stack([np.arange(8) * 1.3 + i, np.full(8, 2.0 * i)]),
        valid_until_s=time_s + 6.4, source=t.SOURCE_DIFFUSION) for i in range(n))
    return t.Plan(plan_id=plan_id, step=round(time_s / 0.1), time_s=time_s, trajectories=trajs)


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return generate_key_pair(tmp_path_factory.mktemp("keys") / "k")


def test_the_key_pair_is_private_and_never_overwritten(keys, tmp_path: Path) -> None:
    private, public = keys
    assert private.name == PRIVATE_KEY_FILE and public.name == PUBLIC_KEY_FILE
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    before = private.read_bytes()
    with pytest.raises(KeyFileError, match="refusing to overwrite"):
        generate_key_pair(private.parent)
    assert private.read_bytes() == before
    (tmp_path / PUBLIC_KEY_FILE).write_text("x")      # one file there is enough to refuse
    with pytest.raises(KeyFileError, match="refusing to overwrite"):
        generate_key_pair(tmp_path)
    assert not (tmp_path / PRIVATE_KEY_FILE).exists()


def test_unusable_key_files_are_refused_with_a_reason(keys, tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match="cannot read"):
        load_private_key(tmp_path / "missing.pem")
    (tmp_path / "junk.pem").write_text("not a key")
    with pytest.raises(KeyFileError, match="not an unencrypted PEM private key"):
        load_private_key(tmp_path / "junk.pem")
    with pytest.raises(KeyFileError, match="not a PEM public key"):
        PlanVerifier.from_file(keys[0])                # the private key where the public one belongs


def test_a_signed_plan_decodes_as_before_and_verifies(keys) -> None:
    signer, verifier = PlanSigner.from_file(keys[0]), PlanVerifier.from_file(keys[1])
    unsigned = wire.encode_plan(_plan(5, 2.0))
    signed = signer.sign(unsigned)
    assert len(signed) == len(unsigned) + SIGNATURE_BYTES
    slot = signature_slot(signed)
    assert (slot.plan_id, slot.step, slot.stamp_ns) == (5, 20, 2_000_000_000)
    # the same trajectories come out of the signed bytes (the signature keeps the CDR alignment)
    a, b = wire.decode_plan(unsigned, {"v0", "v2"}), wire.decode_plan(signed, {"v0", "v2"})
    assert len(b.signature) == SIGNATURE_BYTES and a.signature == b""
    for ta, tb in zip(a.trajectories, b.trajectories, strict=True):
        assert np.array_equal(ta.points_xy_m, tb.points_xy_m) and ta.valid_until_s == tb.valid_until_s
    assert verifier.check(signed, now_s=2.0) is None
    assert verifier.counts()["accepted"] == 1
    with pytest.raises(PlanBytesError, match="already carries"):
        signer.sign(signed)


def test_rclpy_serialized_plans_sign_too(keys) -> None:
    pytest.importorskip("dsip_msgs")
    from dsip_msgs.msg import Plan
    from rclpy.serialization import deserialize_message, serialize_message

    from dsip_ros import conversions

    signed = PlanSigner.from_file(keys[0]).sign(serialize_message(conversions.plan_to_msg(_plan(9, 3.0))))
    msg = deserialize_message(signed, Plan)
    assert len(msg.signature) == SIGNATURE_BYTES and len(msg.trajectories) == 3
    assert PlanVerifier.from_file(keys[1]).check(signed, now_s=3.1) is None


def test_unsigned_forged_stale_replayed_and_malformed_plans_are_rejected_and_counted(keys, tmp_path) -> None:
    signer, verifier = PlanSigner.from_file(keys[0]), PlanVerifier.from_file(keys[1])
    rogue = PlanSigner.from_file(generate_key_pair(tmp_path / "rogue")[0])
    p10 = signer.sign(wire.encode_plan(_plan(10, 4.0)))
    p11 = signer.sign(wire.encode_plan(_plan(11, 4.4)))

    assert verifier.check(wire.encode_plan(_plan(10, 4.0)), 4.0) == "unsigned"
    assert verifier.check(rogue.sign(wire.encode_plan(_plan(10, 4.0))), 4.0) == "forged"
    tampered = bytearray(p10)
    tampered[-20] ^= 0x01                                  # one bit of a trajectory point
    assert verifier.check(bytes(tampered), 4.0) == "forged"
    slot = signature_slot(p10)
    cut_signature = (p10[:slot.length_offset] + struct.pack("<I", 32) + slot.signature[:32]
                     + p10[slot.end_offset:])
    assert verifier.check(cut_signature, 4.0) == "forged"
    # the stamp is signed: moving it forward to look fresh breaks the signature
    restamped = bytearray(p10)
    restamped[4:8] = struct.pack("<i", 9)
    assert verifier.check(bytes(restamped), 9.0) == "forged"
    assert verifier.check(p10, now_s=5.5) == "stale"       # 1.5 s old, max 1 s
    assert verifier.check(p11, now_s=4.4) is None
    assert verifier.check(p11, now_s=4.5) == "replayed"    # the same plan again
    assert verifier.check(p10, now_s=4.5) == "replayed"    # an older plan after a newer one
    assert verifier.check(b"\x00\x01\x00\x00abc", 4.5) == "malformed"
    assert verifier.counts() == {"accepted": 1, "unsigned": 1, "forged": 4, "stale": 1, "replayed": 2,
                                 "malformed": 1}


def test_the_age_limit_is_a_validated_setting(keys) -> None:
    signer = PlanSigner.from_file(keys[0])
    lenient = PlanVerifier.from_file(keys[1], VerifierConfig(max_age_s=5.0))
    assert lenient.check(signer.sign(wire.encode_plan(_plan(1, 1.0))), now_s=5.5) is None
    # without a current time (no states yet) only the signature and the order count
    assert PlanVerifier.from_file(keys[1]).check(signer.sign(wire.encode_plan(_plan(1, 1.0))), None) is None
    with pytest.raises(ValueError, match="max_age_s must be a positive"):
        VerifierConfig(max_age_s=0.0)
